"""The scene of the intersection, built from the core's values. Pure: no rclpy, no Foxglove.

Two parts. The **static scene** is built once per map: every lane as its centreline with its width
(junction-internal lanes apart, they are the movements' paths), the junction polygon, and the
conflict zones of the planner (``planner_node.windows.zones``): for every pair of movements, the
stretch of each movement's path on which a nominal body comes within the footprint gap of the
other movement. A **frame** is built per shown instant: every vehicle as an oriented box (its
state gives the front-bumper centre, so the box centre lies half a length behind it) with who
drives it, and the trajectories of the latest plan.

Who drives a vehicle, from what the live view sees (states and plans; the commands are not
needed): ``stopped`` below ``stopped_below_mps`` whatever drives it; ``planner`` when the latest
plan holds a diffusion trajectory for it that is still valid at the frame's time; ``fallback``
for a fallback trajectory (car-following or stop); ``sumo`` otherwise (no trajectory, a signal
controller's, or an expired one: the executor then hands the vehicle back to SUMO).

The live view (``dsip_ros.live.foxglove_scene``) and ``dsip snapshot`` (``dsip_ros.live.snapshot``)
draw the same scene.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from dsip_ros.types import (
    SOURCE_DIFFUSION,
    SOURCE_FALLBACK,
    IntersectionMap,
    Plan,
    StateSnapshot,
    Trajectory,
    VehicleState,
)

DRIVER_PLANNER = "planner"
DRIVER_FALLBACK = "fallback"
DRIVER_SUMO = "sumo"
DRIVER_STOPPED = "stopped"
DRIVERS = (DRIVER_PLANNER, DRIVER_FALLBACK, DRIVER_SUMO, DRIVER_STOPPED)

# the metrics' halting speed (sim_bridge.metrics.STOP_SPEED_MPS, SUMO's)
STOPPED_BELOW_MPS = 0.1
ZONE_SAMPLE_M = 1.0          # points along a conflict zone's stretch of path
ZONE_WIDTH_M = 1.8           # a zone is drawn as wide as the nominal body it is computed for

# (r, g, b, a), 0..1
DRIVER_RGBA = {
    DRIVER_PLANNER: (0.18, 0.72, 0.32, 1.0),     # green: the planner's diffusion trajectory
    DRIVER_FALLBACK: (1.0, 0.60, 0.0, 1.0),      # orange: a fallback trajectory
    DRIVER_SUMO: (0.30, 0.50, 0.95, 1.0),        # blue: SUMO drives it
    DRIVER_STOPPED: (0.85, 0.10, 0.10, 1.0),     # red: standing
}
SOURCE_RGBA = {
    SOURCE_DIFFUSION: (0.18, 0.72, 0.32, 0.9),
    SOURCE_FALLBACK: (1.0, 0.60, 0.0, 0.9),
}
OTHER_SOURCE_RGBA = (0.6, 0.6, 0.6, 0.9)


class SceneError(ValueError):
    """Inputs the scene cannot be built from (a map without lanes, bad settings)."""


@dataclass(frozen=True)
class SceneSettings:
    stopped_below_mps: float = STOPPED_BELOW_MPS
    # every n-th point of a planned trajectory is drawn (its last point always): 64 points at 0.1 s
    # look the same as 16 at 0.4 s, at a quarter of the cost per frame
    trajectory_stride: int = 4
    zones: bool = True           # conflict zones in the static scene (they need planner_node)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.stopped_below_mps) and self.stopped_below_mps >= 0):
            raise ValueError(f"stopped_below_mps must be finite and >= 0, got {self.stopped_below_mps}")
        if isinstance(self.trajectory_stride, bool) or not isinstance(self.trajectory_stride, int) \
                or self.trajectory_stride < 1:
            raise ValueError(f"trajectory_stride must be an integer >= 1, got {self.trajectory_stride!r}")


# --- the static scene -----------------------------------------------------------------------

@dataclass(frozen=True)
class LaneLine:
    lane_id: str
    internal: bool                                  # a junction-internal lane (id starting with ':')
    width_m: float
    points_xy_m: tuple[tuple[float, float], ...]    # centreline, in driving direction


@dataclass(frozen=True)
class ZoneStrip:
    """On movement ``movement`` (its lanes), the stretch of path that conflicts with ``other``."""

    movement: tuple[str, ...]
    other: tuple[str, ...]
    points_xy_m: tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class StaticScene:
    network_id: str
    lanes: tuple[LaneLine, ...]
    junction_xy_m: tuple[tuple[float, float], ...]
    zones: tuple[ZoneStrip, ...]
    centre_xy_m: tuple[float, float]                # of the junction (of the map without one)
    bounds_m: tuple[float, float, float, float]     # min_x, min_y, max_x, max_y


def _centre(imap: IntersectionMap) -> tuple[float, float]:
    if imap.conflict_area_xy_m:
        pts = np.asarray(imap.conflict_area_xy_m, dtype=float)
        return float(pts[:, 0].mean()), float(pts[:, 1].mean())
    x0, y0, x1, y1 = imap.bounds_m
    return (x0 + x1) / 2, (y0 + y1) / 2


def conflict_zones(imap: IntersectionMap) -> tuple[ZoneStrip, ...]:
    """The planner's conflict zones of a map as stretches of each movement's path, with the
    planner's default settings (``PlannerConfig().zone_settings()``)."""
    from planner_node.config import PlannerConfig
    from planner_node.intake.confirmation import MapIndex, at_arc_length
    from planner_node.windows.zones import ZoneTable

    table = ZoneTable(MapIndex(imap), PlannerConfig().zone_settings())
    out: list[ZoneStrip] = []
    for i, m in enumerate(table.movements):
        end_s = float(m.cum_m[-1])
        for j, other in enumerate(table.movements):
            lo, hi = table.zone_in[i, j], table.zone_out[i, j]
            if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
                continue
            s0 = min(max(m.entry_s_m + lo, 0.0), end_s)
            s1 = min(max(m.entry_s_m + hi, 0.0), end_s)
            if s1 - s0 < 1e-6:
                continue
            n = max(2, math.ceil((s1 - s0) / ZONE_SAMPLE_M) + 1)
            pts = at_arc_length(m.path_xy_m, m.cum_m, np.linspace(s0, s1, n))
            out.append(ZoneStrip(movement=m.lanes, other=other.lanes,
                                 points_xy_m=tuple((float(x), float(y)) for x, y in pts)))
    return tuple(out)


def static_scene(imap: IntersectionMap, settings: SceneSettings | None = None) -> StaticScene:
    """Lanes, junction and (with ``settings.zones``) conflict zones of a map."""
    settings = settings or SceneSettings()
    if not imap.lanes:
        raise SceneError(f"map {imap.network_id!r} has no lanes to draw")
    lanes = tuple(
        LaneLine(lane_id=ln.lane_id, internal=ln.lane_id.startswith(":"), width_m=float(ln.width_m),
                 points_xy_m=tuple((float(x), float(y)) for x, y in ln.centerline_xy_m))
        for ln in imap.lanes if len(ln.centerline_xy_m) >= 2
    )
    zones = conflict_zones(imap) if settings.zones else ()
    return StaticScene(network_id=imap.network_id, lanes=lanes,
                       junction_xy_m=tuple((float(x), float(y)) for x, y in imap.conflict_area_xy_m),
                       zones=zones, centre_xy_m=_centre(imap),
                       bounds_m=tuple(float(b) for b in imap.bounds_m))


# --- frames ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class VehicleBox:
    vehicle_id: str
    centre_x_m: float
    centre_y_m: float
    heading_rad: float
    length_m: float
    width_m: float
    speed_mps: float
    lane_id: str
    driver: str

    def corners_xy_m(self) -> np.ndarray:
        """(4, 2): front left, front right, rear right, rear left."""
        c, s = math.cos(self.heading_rad), math.sin(self.heading_rad)
        ax = np.array([c, s]) * (self.length_m / 2)
        nrm = np.array([-s, c]) * (self.width_m / 2)
        mid = np.array([self.centre_x_m, self.centre_y_m])
        return np.stack([mid + ax + nrm, mid + ax - nrm, mid - ax - nrm, mid - ax + nrm])


@dataclass(frozen=True, eq=False)
class TrajectoryLine:
    vehicle_id: str
    plan_id: int
    source: int
    points_xy_m: np.ndarray          # (n, 2), read-only


@dataclass(frozen=True)
class Frame:
    time_s: float
    step: int
    plan_id: int | None
    vehicles: tuple[VehicleBox, ...]
    trajectories: tuple[TrajectoryLine, ...]
    counts: dict[str, int] = field(default_factory=dict)    # vehicles per driver


def driver_of(state: VehicleState, trajectory: Trajectory | None, time_s: float,
              settings: SceneSettings) -> str:
    if state.speed_mps < settings.stopped_below_mps:
        return DRIVER_STOPPED
    if trajectory is None or trajectory.valid_until_s < time_s:
        return DRIVER_SUMO
    if trajectory.source == SOURCE_DIFFUSION:
        return DRIVER_PLANNER
    if trajectory.source == SOURCE_FALLBACK:
        return DRIVER_FALLBACK
    return DRIVER_SUMO


def vehicle_box(state: VehicleState, driver: str) -> VehicleBox:
    half = state.length_m / 2
    return VehicleBox(
        vehicle_id=state.id, centre_x_m=state.x_m - half * math.cos(state.heading_rad),
        centre_y_m=state.y_m - half * math.sin(state.heading_rad), heading_rad=state.heading_rad,
        length_m=float(state.length_m), width_m=float(state.width_m), speed_mps=state.speed_mps,
        lane_id=state.lane_id, driver=driver,
    )


def trajectory_lines(trajectories: Iterable[Trajectory],
                     settings: SceneSettings) -> tuple[TrajectoryLine, ...]:
    out = []
    k = settings.trajectory_stride
    for tr in trajectories:
        pts = tr.points_xy_m
        if len(pts) == 0:
            continue
        picked = pts[::k]
        if (len(pts) - 1) % k:
            picked = np.concatenate([picked, pts[-1:]])
        picked = np.array(picked, dtype=float)
        picked.setflags(write=False)
        out.append(TrajectoryLine(vehicle_id=tr.vehicle_id, plan_id=tr.plan_id, source=tr.source,
                                  points_xy_m=picked))
    return tuple(out)


def build_frame(snapshot: StateSnapshot, plan: Plan | None, settings: SceneSettings | None = None,
                lines: tuple[TrajectoryLine, ...] | None = None) -> Frame:
    """Every finite vehicle of ``snapshot`` as a box coloured by who drives it under ``plan``, and
    the plan's trajectories as lines (``lines``: already built for this plan, to reuse them)."""
    settings = settings or SceneSettings()
    by_vehicle = {tr.vehicle_id: tr for tr in plan.trajectories} if plan is not None else {}
    counts = dict.fromkeys(DRIVERS, 0)
    boxes = []
    for state in snapshot.vehicles:
        if not state.is_finite():
            continue
        driver = driver_of(state, by_vehicle.get(state.id), snapshot.time_s, settings)
        counts[driver] += 1
        boxes.append(vehicle_box(state, driver))
    if lines is None:
        lines = trajectory_lines(plan.trajectories, settings) if plan is not None else ()
    return Frame(time_s=snapshot.time_s, step=snapshot.step,
                 plan_id=plan.plan_id if plan is not None else None, vehicles=tuple(boxes),
                 trajectories=lines, counts=counts)


# --- the planner's status -------------------------------------------------------------------

@dataclass(frozen=True)
class StatusView:
    """What the live view shows of one dsip_msgs/PlannerStatus."""

    plan_id: int
    step: int
    time_s: float
    query_latency_ms: float
    vehicles_active: int
    vehicles_planned: int
    vehicles_excluded: int
    conflicts_found: int
    conflicts_resolved: int
    cbs_nodes_expanded: int
    fallbacks: int
    fallbacks_total: int
    budget_exceeded: bool

    @property
    def warning(self) -> bool:
        """A query that hit its CBS budget or excluded vehicles is worth a second look."""
        return self.budget_exceeded or self.vehicles_excluded > 0

    def text(self) -> str:
        parts = [f"t={self.time_s:.1f} s plan {self.plan_id} (step {self.step})",
                 f"{self.query_latency_ms:.1f} ms",
                 f"{self.vehicles_planned}/{self.vehicles_active} planned",
                 f"{self.fallbacks} fallbacks ({self.fallbacks_total} total)",
                 f"conflicts {self.conflicts_resolved}/{self.conflicts_found} resolved",
                 f"CBS {self.cbs_nodes_expanded} nodes"]
        if self.vehicles_excluded:
            parts.append(f"{self.vehicles_excluded} excluded")
        if self.budget_exceeded:
            parts.append("CBS budget exceeded")
        return ", ".join(parts)
