"""Frozen value types of the pure core. No ROS imports: ``conversions`` maps them to messages.

Positions are in the SUMO network frame (metres, x east, y north); headings follow REP 103
(radians CCW from east, see ``geometry``); times are simulation seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class VehicleState:
    id: str
    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float
    accel_mps2: float
    lane_id: str
    route_edges: tuple[str, ...]
    route_index: int = 0
    length_m: float = 5.0
    width_m: float = 1.8

    def is_finite(self) -> bool:
        return all(
            math.isfinite(v)
            for v in (self.x_m, self.y_m, self.heading_rad, self.speed_mps, self.accel_mps2,
                      self.length_m, self.width_m)
        )


@dataclass(frozen=True)
class StateSnapshot:
    """All active vehicles after one simulation step."""

    step: int
    time_s: float
    step_length_s: float
    vehicles: tuple[VehicleState, ...]


# Trajectory sources, mirrored by dsip_msgs/Trajectory SOURCE_* constants.
SOURCE_DIFFUSION = 0
SOURCE_FALLBACK = 1
SOURCE_SIGNAL = 2


@dataclass(frozen=True, eq=False)
class Trajectory:
    """points_xy_m[k] is the target position at start_time_s + k * time_step_s.

    ``headings_rad`` / ``speeds_mps`` are optional (None when the planner did not set them).
    Arrays are copied and made read-only so that a Trajectory really is a value.
    """

    vehicle_id: str
    plan_id: int
    start_time_s: float
    time_step_s: float
    points_xy_m: np.ndarray
    valid_until_s: float
    source: int = SOURCE_DIFFUSION
    headings_rad: np.ndarray | None = None
    speeds_mps: np.ndarray | None = None

    def __post_init__(self) -> None:
        pts = np.array(self.points_xy_m, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 2:
            raise ValueError(f"trajectory of {self.vehicle_id!r}: points must be (T, 2), got {pts.shape}")
        pts.setflags(write=False)
        object.__setattr__(self, "points_xy_m", pts)
        for name in ("headings_rad", "speeds_mps"):
            arr = getattr(self, name)
            if arr is not None:
                arr = np.array(arr, dtype=float)
                if arr.shape != (pts.shape[0],):
                    raise ValueError(
                        f"trajectory of {self.vehicle_id!r}: {name} must have {pts.shape[0]} values, "
                        f"got shape {arr.shape}"
                    )
                arr.setflags(write=False)
                object.__setattr__(self, name, arr)

    @property
    def num_points(self) -> int:
        return int(self.points_xy_m.shape[0])

    @property
    def end_time_s(self) -> float:
        return self.start_time_s + (self.num_points - 1) * self.time_step_s

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Trajectory):
            return NotImplemented

        def same(a: np.ndarray | None, b: np.ndarray | None) -> bool:
            return (a is None and b is None) or (
                a is not None and b is not None and np.array_equal(a, b)
            )

        return (
            self.vehicle_id == other.vehicle_id and self.plan_id == other.plan_id
            and self.start_time_s == other.start_time_s and self.time_step_s == other.time_step_s
            and self.valid_until_s == other.valid_until_s and self.source == other.source
            and np.array_equal(self.points_xy_m, other.points_xy_m)
            and same(self.headings_rad, other.headings_rad) and same(self.speeds_mps, other.speeds_mps)
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True)
class Plan:
    plan_id: int
    step: int
    time_s: float
    trajectories: tuple[Trajectory, ...] = field(default_factory=tuple)


# Command modes, mirrored by dsip_msgs/VehicleCommand MODE_* constants.
MODE_TRAJECTORY = 0
MODE_SUMO = 1


@dataclass(frozen=True)
class VehicleCommand:
    vehicle_id: str
    step: int
    mode: int
    x_m: float = math.nan
    y_m: float = math.nan
    heading_rad: float = math.nan
    speed_mps: float = math.nan
    plan_id: int = 0
    reason: str = ""


@dataclass(frozen=True)
class DiskConstraint:
    """b = (c, rho, H) of the seed's eq. 21: keep out of a disk during time indices [h_start, h_end]."""

    center_xy_m: tuple[float, float]
    radius_m: float
    h_start: int
    h_end: int

    def __post_init__(self) -> None:
        if not (math.isfinite(self.center_xy_m[0]) and math.isfinite(self.center_xy_m[1])):
            raise ValueError(f"disk constraint centre must be finite, got {self.center_xy_m}")
        if not (self.radius_m > 0 and math.isfinite(self.radius_m)):
            raise ValueError(f"disk constraint radius must be a positive finite number, got {self.radius_m}")
        if self.h_start > self.h_end or self.h_start < 0:
            raise ValueError(
                f"disk constraint time window [{self.h_start}, {self.h_end}] is empty or negative"
            )


@dataclass(frozen=True)
class LaneShape:
    lane_id: str
    edge_id: str
    index: int
    width_m: float
    speed_limit_mps: float
    centerline_xy_m: tuple[tuple[float, float], ...]
    allowed_next_lanes: tuple[str, ...] = ()


@dataclass(frozen=True)
class IntersectionMap:
    network_id: str
    lanes: tuple[LaneShape, ...]
    edges: tuple[tuple[str, tuple[str, ...]], ...]   # (edge_id, lane ids rightmost first)
    bounds_m: tuple[float, float, float, float]     # min_x, min_y, max_x, max_y
    conflict_area_xy_m: tuple[tuple[float, float], ...] = ()

    def lane(self, lane_id: str) -> LaneShape:
        for lane in self.lanes:
            if lane.lane_id == lane_id:
                return lane
        raise KeyError(f"lane {lane_id!r} is not in map {self.network_id!r}")

    def edge_lanes(self, edge_id: str) -> tuple[str, ...]:
        for eid, lanes in self.edges:
            if eid == edge_id:
                return lanes
        raise KeyError(f"edge {edge_id!r} is not in map {self.network_id!r}")
