"""The scene (``dsip_ros.live.scene``) as Foxglove messages: SceneUpdate, Log, FrameTransform.

No rclpy. Every entity lies in the ``map`` frame (SUMO's, metres); a ``junction`` frame at the
junction's centre gives the 3D panel a point to follow whatever the layout's offset. A vehicle
is one entity ``vehicle/<id>`` holding one cube, with its driver and speed as metadata (the 3D
panel shows them on a click; kept to two, as they are built for every vehicle of every frame);
a planned trajectory is one entity ``trajectory/<id>`` holding one line. Each frame's update
first deletes every entity of its topic, so vehicles that have left disappear.
"""

from __future__ import annotations

import math

from foxglove.messages import (
    Color,
    CubePrimitive,
    FrameTransform,
    KeyValuePair,
    LinePrimitive,
    LinePrimitiveLineType,
    Log,
    LogLevel,
    Point3,
    Pose,
    Quaternion,
    SceneEntity,
    SceneEntityDeletion,
    SceneEntityDeletionType,
    SceneUpdate,
    Timestamp,
    Vector3,
)

from dsip_ros.live import scene as sc

MAP_FRAME = "map"
JUNCTION_FRAME = "junction"
VEHICLE_HEIGHT_M = 1.5
TRAJECTORY_Z_M = 0.3          # above the road, below the roofs
ZONE_Z_M = 0.05
INTERNAL_LANE_LINE_M = 0.15   # junction-internal lanes overlap: drawn as thin paths, not surfaces

LANE_RGBA = (0.30, 0.30, 0.32, 1.0)
INTERNAL_LANE_RGBA = (0.75, 0.75, 0.75, 0.8)
JUNCTION_RGBA = (1.0, 1.0, 1.0, 0.9)
ZONE_RGBA = (0.95, 0.15, 0.15, 0.10)       # translucent: where many zones overlap it is darker


def _color(rgba: tuple[float, float, float, float]) -> Color:
    r, g, b, a = rgba
    return Color(r=r, g=g, b=b, a=a)


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(sec=stamp_ns // 1_000_000_000, nsec=stamp_ns % 1_000_000_000)


def _points(xy, z: float) -> list[Point3]:
    return [Point3(x=float(x), y=float(y), z=z) for x, y in xy]


def _yaw(heading_rad: float) -> Quaternion:
    return Quaternion(x=0.0, y=0.0, z=math.sin(heading_rad / 2), w=math.cos(heading_rad / 2))


_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)


def static_update(static: sc.StaticScene, stamp_ns: int) -> SceneUpdate:
    """Lanes (road surfaces as wide lines), junction outline and conflict zones."""
    ts = timestamp(stamp_ns)
    lanes = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, points=_points(ln.points_xy_m, 0.0),
                           thickness=INTERNAL_LANE_LINE_M if ln.internal else ln.width_m,
                           color=_color(INTERNAL_LANE_RGBA if ln.internal else LANE_RGBA))
             for ln in sorted(static.lanes, key=lambda ln: ln.internal)]
    entities = [SceneEntity(timestamp=ts, frame_id=MAP_FRAME, id="lanes", lines=lanes,
                            metadata=[KeyValuePair(key="network", value=static.network_id)])]
    if static.junction_xy_m:
        entities.append(SceneEntity(timestamp=ts, frame_id=MAP_FRAME, id="junction", lines=[
            LinePrimitive(type=LinePrimitiveLineType.LineLoop, points=_points(static.junction_xy_m, 0.02),
                          thickness=0.2, color=_color(JUNCTION_RGBA))]))
    if static.zones:
        entities.append(SceneEntity(timestamp=ts, frame_id=MAP_FRAME, id="conflict_zones", lines=[
            LinePrimitive(type=LinePrimitiveLineType.LineStrip, points=_points(z.points_xy_m, ZONE_Z_M),
                          thickness=sc.ZONE_WIDTH_M, color=_color(ZONE_RGBA))
            for z in static.zones],
            metadata=[KeyValuePair(key="zones", value=str(len(static.zones)))]))
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
                       entities=entities)


def junction_transform(static: sc.StaticScene, stamp_ns: int) -> FrameTransform:
    x, y = static.centre_xy_m
    return FrameTransform(timestamp=timestamp(stamp_ns), parent_frame_id=MAP_FRAME,
                          child_frame_id=JUNCTION_FRAME, translation=Vector3(x=x, y=y, z=0.0),
                          rotation=_IDENTITY)


def vehicles_update(frame: sc.Frame, stamp_ns: int) -> SceneUpdate:
    ts = timestamp(stamp_ns)
    colors = {d: _color(rgba) for d, rgba in sc.DRIVER_RGBA.items()}
    entities = []
    for v in frame.vehicles:
        cube = CubePrimitive(
            pose=Pose(position=Vector3(x=v.centre_x_m, y=v.centre_y_m, z=VEHICLE_HEIGHT_M / 2),
                      orientation=_yaw(v.heading_rad)),
            size=Vector3(x=v.length_m, y=v.width_m, z=VEHICLE_HEIGHT_M), color=colors[v.driver])
        entities.append(SceneEntity(
            timestamp=ts, frame_id=MAP_FRAME, id=f"vehicle/{v.vehicle_id}", cubes=[cube],
            metadata=[KeyValuePair(key="driver", value=v.driver),
                      KeyValuePair(key="speed_mps", value=f"{v.speed_mps:.1f}")]))
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
                       entities=entities)


def trajectories_update(frame: sc.Frame, stamp_ns: int) -> SceneUpdate:
    ts = timestamp(stamp_ns)
    colors = {s: _color(rgba) for s, rgba in sc.SOURCE_RGBA.items()}
    other = _color(sc.OTHER_SOURCE_RGBA)
    entities = [SceneEntity(
        timestamp=ts, frame_id=MAP_FRAME, id=f"trajectory/{tr.vehicle_id}",
        lines=[LinePrimitive(type=LinePrimitiveLineType.LineStrip,
                             points=_points(tr.points_xy_m, TRAJECTORY_Z_M), thickness=0.25,
                             color=colors.get(tr.source, other))])
        for tr in frame.trajectories]
    return SceneUpdate(deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
                       entities=entities)


def status_log(status: sc.StatusView, stamp_ns: int) -> Log:
    return Log(timestamp=timestamp(stamp_ns), level=LogLevel.Warning if status.warning else LogLevel.Info,
               message=status.text(), name="dsip_planner")

