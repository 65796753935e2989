"""``dsip snapshot``: the scene of a bag at one simulation time, drawn with matplotlib.

The scene is the live view's (``dsip_ros.live.scene``): lanes at their widths, the junction, the
planner's conflict zones, every vehicle as an oriented box coloured by who drives it, and the
trajectories of the latest plan. The time is the simulation time of the states (their header
stamp, seconds from the run's start). The states message shown is the last one at or before it;
the plan, the last one made at or before it. No rclpy node: messages are decoded from the bag's
CDR bytes (``dsip_ros.wire``; the map with rclpy's deserializer).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dsip_ros import topics, wire
from dsip_ros import types as t
from dsip_ros.bag.reader import BagReader
from dsip_ros.live import scene as sc

# a plan is made from the states of its step and published a query later: read this far past the
# wanted time for a plan made at or before it
PLAN_LOOKAHEAD_S = 5.0


class SnapshotError(ValueError):
    """A snapshot that cannot be drawn; the message names why."""


class MissingTopicError(SnapshotError):
    """The bag lacks a topic the scene needs (the states or the map)."""


class TimeOutsideBagError(SnapshotError):
    """The wanted time is not within the bag's states."""


@dataclass(frozen=True)
class SnapshotScene:
    static: sc.StaticScene
    frame: sc.Frame
    first_time_s: float          # of the bag's states
    last_time_s: float
    has_plans: bool


class _Everyone:
    def __contains__(self, vehicle_id: object) -> bool:
        return True


def _read_map(reader: BagReader) -> t.IntersectionMap:
    from dsip_msgs.msg import IntersectionMap
    from rclpy.serialization import deserialize_message

    from dsip_ros.conversions import map_from_msg

    last = None
    for message in reader.messages([topics.MAP]):
        last = message
    if last is None:
        raise MissingTopicError(f"{reader.path} has no {topics.MAP} message: the map was not recorded")
    try:
        return map_from_msg(deserialize_message(last.data, IntersectionMap))
    except Exception as exc:  # rclpy raises plain exceptions for bad CDR
        raise SnapshotError(f"{reader.path}: its {topics.MAP} message cannot be read: {exc}") from exc


def scene_at(bag: str | Path, time_s: float, settings: sc.SceneSettings | None = None) -> SnapshotScene:
    """The scene of ``bag`` at simulation time ``time_s``. Raises MissingTopicError,
    TimeOutsideBagError or SnapshotError, each naming the problem; BagError for a bag that
    cannot be read at all."""
    settings = settings or sc.SceneSettings()
    if not math.isfinite(time_s):
        raise TimeOutsideBagError(f"--time must be a finite number of seconds, got {time_s}")
    with BagReader(bag) as reader:
        names = {s.topic.name for s in reader.topics}
        missing = [name for name in (topics.VEHICLE_STATES, topics.MAP) if name not in names]
        if missing:
            raise MissingTopicError(
                f"{bag} has no {' and no '.join(missing)}: a snapshot needs the vehicle states and the map "
                f"(recorded by `dsip run --record`); its topics: {sorted(names)}")
        imap = _read_map(reader)
        first = last = None
        step_s = 0.0
        ended = True                 # the scan reached the bag's last states
        chosen: bytes | None = None
        chosen_plan: bytes | None = None
        for message in reader.messages([topics.VEHICLE_STATES, topics.PLAN]):
            try:
                if message.topic == topics.VEHICLE_STATES:
                    head = wire.decode_states_header(message.data)
                    stamp, step_s = head.time_s, head.step_length_s
                    first = stamp if first is None else min(first, stamp)
                    last = stamp if last is None else max(last, stamp)
                    if stamp <= time_s + 1e-9:
                        chosen = message.data
                    elif stamp > time_s + PLAN_LOOKAHEAD_S:
                        ended = False
                        break
                elif wire.decode_plan(message.data, ()).time_s <= time_s + 1e-9:
                    chosen_plan = message.data
            except wire.WireError as exc:
                raise SnapshotError(f"{bag}: a {message.topic} message cannot be read: {exc}") from exc
        if first is None or last is None:
            raise MissingTopicError(f"{bag} lists {topics.VEHICLE_STATES} but holds no such message")
        # a time within one step after the last states shows them (the bag's end)
        if chosen is None:
            raise TimeOutsideBagError(f"--time {time_s:g} s is before the bag's first vehicle states, at "
                                      f"{first:.1f} s (simulation time)")
        if ended and time_s > last + max(step_s, 1e-9):
            raise TimeOutsideBagError(f"--time {time_s:g} s is after the bag's last vehicle states: they run "
                                      f"from {first:.1f} s to {last:.1f} s (simulation time)")
        snapshot = wire.decode_states(chosen)
        plan = None
        if chosen_plan is not None:
            got = wire.decode_plan(chosen_plan, _Everyone())
            plan = t.Plan(plan_id=got.plan_id, step=got.step, time_s=got.time_s,
                          trajectories=got.trajectories)
        has_plans = topics.PLAN in names
    return SnapshotScene(static=sc.static_scene(imap, settings),
                         frame=sc.build_frame(snapshot, plan, settings),
                         first_time_s=first, last_time_s=last, has_plans=has_plans)


# --- drawing ----------------------------------------------------------------------------------

def strip_polygon(points_xy_m, width_m: float) -> np.ndarray:
    """The outline of a polyline widened to ``width_m``: left side forward, right side back. At a
    vertex the offset is along the mean of its segments' normals."""
    pts = np.asarray(points_xy_m, dtype=float)
    d = np.diff(pts, axis=0)
    seg = d / np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)[:, None]
    tangent = np.vstack([seg[:1], seg[:-1] + seg[1:], seg[-1:]])
    tangent /= np.maximum(np.hypot(tangent[:, 0], tangent[:, 1]), 1e-12)[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1) * (width_m / 2)
    return np.vstack([pts + normal, (pts - normal)[::-1]])


def view_box(static: sc.StaticScene, radius_m: float | None) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1): the map's bounds, or a square of half-side ``radius_m`` on the junction."""
    if radius_m is None:
        return static.bounds_m
    cx, cy = static.centre_xy_m
    return cx - radius_m, cy - radius_m, cx + radius_m, cy + radius_m


def draw(scene: SnapshotScene, out: Path, *, title: str = "", radius_m: float | None = None,
         size_in: float = 8.0, dpi: int = 150) -> Path:
    """Write the scene as a PNG to ``out``; returns ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection, PolyCollection
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    static, frame = scene.static, scene.frame
    fig, ax = plt.subplots(figsize=(size_in, size_in), dpi=dpi)
    try:
        ax.set_facecolor("#e9ede6")
        roads = [strip_polygon(ln.points_xy_m, ln.width_m) for ln in static.lanes if not ln.internal]
        ax.add_collection(PolyCollection(roads, facecolors="#5a5a5e", edgecolors="#a0a0a4", linewidths=0.3,
                                         zorder=1))
        if static.junction_xy_m:
            ax.add_collection(PolyCollection([np.asarray(static.junction_xy_m)], facecolors="#5a5a5e",
                                             edgecolors="white", linewidths=0.6, zorder=1))
        ax.add_collection(LineCollection([np.asarray(ln.points_xy_m) for ln in static.lanes if ln.internal],
                                         colors="#c8c8c8", linewidths=0.4, alpha=0.8, zorder=2))
        if static.zones:
            zones = [strip_polygon(z.points_xy_m, sc.ZONE_WIDTH_M) for z in static.zones]
            ax.add_collection(PolyCollection(zones, facecolors=(0.95, 0.15, 0.15, 0.08), edgecolors="none",
                                             zorder=3))
        lines = [tr.points_xy_m for tr in frame.trajectories if len(tr.points_xy_m) >= 2]
        colors = [sc.SOURCE_RGBA.get(tr.source, sc.OTHER_SOURCE_RGBA) for tr in frame.trajectories
                  if len(tr.points_xy_m) >= 2]
        ax.add_collection(LineCollection(lines, colors=colors, linewidths=0.9, zorder=4))
        boxes = [v.corners_xy_m() for v in frame.vehicles]
        ax.add_collection(PolyCollection(boxes, facecolors=[sc.DRIVER_RGBA[v.driver] for v in frame.vehicles],
                                         edgecolors="black", linewidths=0.3, zorder=5))
        x0, y0, x1, y1 = view_box(static, radius_m)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        handles = [Patch(facecolor=sc.DRIVER_RGBA[d], edgecolor="black",
                         label=f"{d} ({frame.counts.get(d, 0)})") for d in sc.DRIVERS]
        if frame.trajectories:
            handles.append(Line2D([], [], color=sc.SOURCE_RGBA[t.SOURCE_DIFFUSION],
                                  label="planned trajectory"))
        if static.zones:
            handles.append(Patch(facecolor=(0.95, 0.15, 0.15, 0.3), label="conflict zones"))
        ax.legend(handles=handles, loc="upper right", fontsize=7, framealpha=0.9)
        plan = f", plan {frame.plan_id}" if frame.plan_id is not None else ", no plan"
        ax.set_title(title or f"{static.network_id}: t = {frame.time_s:.1f} s (step {frame.step}), "
                              f"{len(frame.vehicles)} vehicles{plan}", fontsize=9)
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, bbox_inches="tight")
    finally:
        plt.close(fig)
    return out
