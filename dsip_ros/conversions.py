"""The one place where core value types become dsip_msgs messages and back.

Imports generated message classes (no rclpy node machinery), so the core stays free of ROS.
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time as TimeMsg
from dsip_msgs import msg as dm
from geometry_msgs.msg import Point, Point32

from dsip_ros import types as t

_NS = 1_000_000_000


def time_to_msg(time_s: float) -> TimeMsg:
    if not math.isfinite(time_s) or time_s < 0:
        raise ValueError(f"simulation time must be finite and >= 0, got {time_s}")
    ns = round(time_s * _NS)
    return TimeMsg(sec=ns // _NS, nanosec=ns % _NS)


def time_from_msg(msg: TimeMsg) -> float:
    return msg.sec + msg.nanosec / _NS


def duration_to_msg(duration_s: float) -> DurationMsg:
    if not math.isfinite(duration_s) or duration_s < 0:
        raise ValueError(f"duration must be finite and >= 0, got {duration_s}")
    ns = round(duration_s * _NS)
    return DurationMsg(sec=ns // _NS, nanosec=ns % _NS)


def duration_from_msg(msg: DurationMsg) -> float:
    return msg.sec + msg.nanosec / _NS


# --- vehicle states -------------------------------------------------------------------------

def vehicle_state_to_msg(state: t.VehicleState) -> dm.VehicleState:
    return dm.VehicleState(
        id=state.id, x_m=float(state.x_m), y_m=float(state.y_m),
        heading_rad=float(state.heading_rad), speed_mps=float(state.speed_mps),
        accel_mps2=float(state.accel_mps2), lane_id=state.lane_id,
        route_index=int(state.route_index), route_edges=list(state.route_edges),
        length_m=float(state.length_m), width_m=float(state.width_m),
    )


def vehicle_state_from_msg(msg: dm.VehicleState) -> t.VehicleState:
    return t.VehicleState(
        id=msg.id, x_m=msg.x_m, y_m=msg.y_m, heading_rad=msg.heading_rad,
        speed_mps=msg.speed_mps, accel_mps2=msg.accel_mps2, lane_id=msg.lane_id,
        route_edges=tuple(msg.route_edges), route_index=msg.route_index,
        length_m=float(msg.length_m), width_m=float(msg.width_m),
    )


def snapshot_to_msg(snapshot: t.StateSnapshot) -> dm.VehicleStateArray:
    msg = dm.VehicleStateArray(step=snapshot.step, step_length_s=snapshot.step_length_s)
    msg.header.stamp = time_to_msg(snapshot.time_s)
    msg.header.frame_id = "map"
    msg.vehicles = [vehicle_state_to_msg(v) for v in snapshot.vehicles]
    return msg


def snapshot_from_msg(msg: dm.VehicleStateArray) -> t.StateSnapshot:
    return t.StateSnapshot(
        step=msg.step, time_s=time_from_msg(msg.header.stamp), step_length_s=msg.step_length_s,
        vehicles=tuple(vehicle_state_from_msg(v) for v in msg.vehicles),
    )


# --- trajectories and plans -----------------------------------------------------------------

def trajectory_to_msg(traj: t.Trajectory) -> dm.Trajectory:
    msg = dm.Trajectory(vehicle_id=traj.vehicle_id, plan_id=traj.plan_id, source=traj.source)
    msg.start_time = time_to_msg(traj.start_time_s)
    msg.time_step = duration_to_msg(traj.time_step_s)
    msg.valid_until = time_to_msg(traj.valid_until_s)
    n = traj.num_points
    headings = traj.headings_rad if traj.headings_rad is not None else np.zeros(n)
    speeds = traj.speeds_mps if traj.speeds_mps is not None else np.zeros(n)
    msg.points = [
        dm.TrajectoryPoint(
            x_m=float(x), y_m=float(y),
            has_heading=traj.headings_rad is not None, heading_rad=float(h),
            has_speed=traj.speeds_mps is not None, speed_mps=float(s),
        )
        for (x, y), h, s in zip(traj.points_xy_m, headings, speeds, strict=True)
    ]
    return msg


def trajectory_from_msg(msg: dm.Trajectory) -> t.Trajectory:
    """Convert; raises ValueError when the message is malformed (no points, mixed optional fields)."""
    if not msg.points:
        raise ValueError(f"trajectory of {msg.vehicle_id!r} (plan {msg.plan_id}) has no points")
    has_heading = {p.has_heading for p in msg.points}
    has_speed = {p.has_speed for p in msg.points}
    if len(has_heading) != 1 or len(has_speed) != 1:
        raise ValueError(
            f"trajectory of {msg.vehicle_id!r} (plan {msg.plan_id}) sets heading/speed on some points only"
        )
    xy = np.array([(p.x_m, p.y_m) for p in msg.points], dtype=float)
    return t.Trajectory(
        vehicle_id=msg.vehicle_id, plan_id=msg.plan_id,
        start_time_s=time_from_msg(msg.start_time), time_step_s=duration_from_msg(msg.time_step),
        points_xy_m=xy, valid_until_s=time_from_msg(msg.valid_until), source=msg.source,
        headings_rad=np.array([p.heading_rad for p in msg.points]) if has_heading == {True} else None,
        speeds_mps=np.array([p.speed_mps for p in msg.points]) if has_speed == {True} else None,
    )


def plan_to_msg(plan: t.Plan) -> dm.Plan:
    msg = dm.Plan(plan_id=plan.plan_id, step=plan.step)
    msg.header.stamp = time_to_msg(plan.time_s)
    msg.header.frame_id = "map"
    msg.trajectories = [trajectory_to_msg(tr) for tr in plan.trajectories]
    return msg


def plan_from_msg(msg: dm.Plan) -> t.Plan:
    return t.Plan(
        plan_id=msg.plan_id, step=msg.step, time_s=time_from_msg(msg.header.stamp),
        trajectories=tuple(trajectory_from_msg(tr) for tr in msg.trajectories),
    )


# --- commands -------------------------------------------------------------------------------

def command_to_msg(cmd: t.VehicleCommand) -> dm.VehicleCommand:
    return dm.VehicleCommand(
        vehicle_id=cmd.vehicle_id, step=cmd.step, mode=cmd.mode, x_m=float(cmd.x_m),
        y_m=float(cmd.y_m), heading_rad=float(cmd.heading_rad), speed_mps=float(cmd.speed_mps),
        plan_id=cmd.plan_id, reason=cmd.reason,
    )


def command_from_msg(msg: dm.VehicleCommand) -> t.VehicleCommand:
    return t.VehicleCommand(
        vehicle_id=msg.vehicle_id, step=msg.step, mode=msg.mode, x_m=msg.x_m, y_m=msg.y_m,
        heading_rad=msg.heading_rad, speed_mps=msg.speed_mps, plan_id=msg.plan_id, reason=msg.reason,
    )


# --- map ------------------------------------------------------------------------------------

def map_to_msg(imap: t.IntersectionMap) -> dm.IntersectionMap:
    msg = dm.IntersectionMap(network_id=imap.network_id)
    msg.header.frame_id = "map"
    msg.min_x_m, msg.min_y_m, msg.max_x_m, msg.max_y_m = (float(b) for b in imap.bounds_m)
    msg.lanes = [
        dm.LaneShape(
            lane_id=lane.lane_id, edge_id=lane.edge_id, index=lane.index, width_m=lane.width_m,
            speed_limit_mps=lane.speed_limit_mps,
            centerline=[Point(x=float(x), y=float(y), z=0.0) for x, y in lane.centerline_xy_m],
            allowed_next_lanes=list(lane.allowed_next_lanes),
        )
        for lane in imap.lanes
    ]
    msg.edges = [
        dm.EdgeLanes(edge_id=eid, lane_ids=list(lanes), internal=eid.startswith(":"))
        for eid, lanes in imap.edges
    ]
    msg.conflict_area.points = [Point32(x=float(x), y=float(y), z=0.0) for x, y in imap.conflict_area_xy_m]
    return msg


def map_from_msg(msg: dm.IntersectionMap) -> t.IntersectionMap:
    return t.IntersectionMap(
        network_id=msg.network_id,
        lanes=tuple(
            t.LaneShape(
                lane_id=ln.lane_id, edge_id=ln.edge_id, index=ln.index, width_m=float(ln.width_m),
                speed_limit_mps=float(ln.speed_limit_mps),
                centerline_xy_m=tuple((p.x, p.y) for p in ln.centerline),
                allowed_next_lanes=tuple(ln.allowed_next_lanes),
            )
            for ln in msg.lanes
        ),
        edges=tuple((e.edge_id, tuple(e.lane_ids)) for e in msg.edges),
        bounds_m=(msg.min_x_m, msg.min_y_m, msg.max_x_m, msg.max_y_m),
        conflict_area_xy_m=tuple((float(p.x), float(p.y)) for p in msg.conflict_area.points),
    )
