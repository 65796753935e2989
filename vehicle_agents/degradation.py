"""Safe degradation without a fresh verified plan: the minimal-risk manoeuvre (pure core).

An executor host is *degraded* when its newest verified plan is older than ``fresh_plan_s``
(plans come every 0.4 s; lost, delayed or rejected plans, or a planner that is down). Then:

1. A vehicle keeps following its last verified trajectory while it covers the time asked: every
   trajectory of one plan was verified against the others of that plan for its whole horizon, so
   following it is what keeps the vehicles apart.
2. The minimal-risk manoeuvre (MRM) is braking *along that trajectory's own path* (its lane, the
   space the planner gave the vehicle) at ``comfortable_decel_mps2`` until standstill, then holding
   there. It starts as late as it can while still being comfortable: when the rest of the path is
   just long enough to stop in, stopping at its end at the latest (``path_end``), or, for a vehicle
   before the junction whose
   trajectory enters the junction but ends before leaving it, when it must brake to stop
   ``stop_margin_m`` before the junction (``before_junction``; up to ``max_decel_mps2`` there).
   A vehicle never enters the junction on a trajectory that does not cover its whole crossing,
   unless it can no longer stop before it below ``max_decel_mps2``: then it is so close that it
   keeps its verified trajectory into the junction (counted, ``junction_too_close``).
3. Once one vehicle of a host brakes from ``host_brake_min_speed_mps`` or faster (a vehicle that
   is already about to stand still, e.g. in a queue, only holds where its trajectory ends), every
   vehicle of that host still approaching the junction brakes too, at the same deceleration from
   the same step: a vehicle following a braking leader on its old trajectory would run into it.
   Vehicles inside the junction keep clearing it on their trajectories, and vehicles leaving it
   are not held up (their followers are clearing the junction behind them); like every vehicle
   they brake within the rest of their path when it runs short. A vehicle with no trajectory at
   all (none yet, or withdrawn by the newest plan) is SUMO's, as with a fresh plan.

Why not hand every degraded vehicle to SUMO: SUMO's car-following drives a vehicle at the speed
limit into the junction with no knowledge of the crossing trajectories the planner booked; braking
in lane on the verified path is the choice that can only give way. Its commands are ordinary
MODE_TRAJECTORY commands (moveToXY along the path), with the MRM reason in the command.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dsip_ros.types import MODE_TRAJECTORY, Trajectory, VehicleCommand

REASON_DEGRADED_FOLLOW = "degraded_follow"     # no fresh plan: following the last verified trajectory
REASON_MRM_PATH_END = "mrm_path_end"           # braking to stop within the rest of its path
REASON_MRM_BEFORE_JUNCTION = "mrm_before_junction"   # braking to stop before a junction it cannot cross
REASON_MRM_WITH_HOST = "mrm_with_host"         # braking because another vehicle of the host brakes
REASON_JUNCTION_TOO_CLOSE = "junction_too_close"   # cannot stop before the junction: keeps its trajectory
DEGRADATION_REASONS = (REASON_DEGRADED_FOLLOW, REASON_MRM_PATH_END, REASON_MRM_BEFORE_JUNCTION,
                       REASON_MRM_WITH_HOST, REASON_JUNCTION_TOO_CLOSE)
MRM_REASONS = (REASON_MRM_PATH_END, REASON_MRM_BEFORE_JUNCTION, REASON_MRM_WITH_HOST)

_EPS = 1e-9


@dataclass(frozen=True)
class DegradationConfig:
    """When a host is degraded, and how its vehicles brake."""

    fresh_plan_s: float = 1.0             # a newest verified plan older than this: degraded
    comfortable_decel_mps2: float = 3.0   # the MRM's braking
    max_decel_mps2: float = 6.0           # at most this to stop before a junction (abrupt is 9 m/s^2)
    stop_margin_m: float = 1.0            # stop this far before the junction
    # a vehicle that begins its manoeuvre slower than this stops within a hand's breadth of where
    # its trajectory would hold it: it does not make the rest of its host brake
    host_brake_min_speed_mps: float = 1.0

    def __post_init__(self) -> None:
        for name in ("fresh_plan_s", "comfortable_decel_mps2", "max_decel_mps2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        if self.max_decel_mps2 < self.comfortable_decel_mps2:
            raise ValueError(f"max_decel_mps2 ({self.max_decel_mps2}) must be at least "
                             f"comfortable_decel_mps2 ({self.comfortable_decel_mps2})")
        for name in ("stop_margin_m", "host_brake_min_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value}")


class JunctionArea:
    """The junction polygon (the map's conflict area): which points are inside, where its centre is."""

    def __init__(self, polygon_xy_m) -> None:
        poly = np.asarray(polygon_xy_m, dtype=float).reshape(-1, 2)
        if len(poly) < 3 or not np.isfinite(poly).all():
            raise ValueError(f"a junction polygon needs at least 3 finite points, got {len(poly)}")
        self.polygon = poly
        self.centre = poly.mean(axis=0)

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Inside (even-odd rule) for each point of an (n, 2) array."""
        pts = np.asarray(xy, dtype=float).reshape(-1, 2)
        x, y = pts[:, 0][:, None], pts[:, 1][:, None]
        a, b = self.polygon, np.roll(self.polygon, -1, axis=0)
        ax, ay, bx, by = a[:, 0][None], a[:, 1][None], b[:, 0][None], b[:, 1][None]
        crosses = (ay > y) != (by > y)
        with np.errstate(divide="ignore", invalid="ignore"):
            x_at = ax + (y - ay) * (bx - ax) / (by - ay)
        return (crosses & (x < x_at)).sum(axis=1) % 2 == 1

    def approaching(self, x_m: float, y_m: float, heading_rad: float) -> bool:
        """Outside the junction and heading towards its centre."""
        if bool(self.contains(np.array([[x_m, y_m]]))[0]):
            return False
        to_c = self.centre - np.array([x_m, y_m])
        return float(to_c[0] * math.cos(heading_rad) + to_c[1] * math.sin(heading_rad)) > 0.0


@dataclass(frozen=True)
class Brake:
    """A braking manoeuvre along a trajectory's path: from arc length ``start_s_m`` at
    ``start_time_s`` with ``speed_mps``, decelerating at ``decel_mps2``, never past ``stop_s_m``."""

    reason: str
    start_time_s: float
    start_s_m: float
    speed_mps: float
    decel_mps2: float
    stop_s_m: float

    def arc_at(self, time_s: float) -> tuple[float, float]:
        """(arc length, speed) at ``time_s``."""
        tau = max(time_s - self.start_time_s, 0.0)
        t_stop = self.speed_mps / self.decel_mps2 if self.decel_mps2 > 0 else math.inf
        tc = min(tau, t_stop)
        s = self.start_s_m + self.speed_mps * tc - 0.5 * self.decel_mps2 * tc * tc
        speed = max(self.speed_mps - self.decel_mps2 * tc, 0.0)
        if s >= self.stop_s_m:
            return self.stop_s_m, 0.0
        return s, speed


def _arc(traj: Trajectory) -> np.ndarray:
    d = np.diff(np.asarray(traj.points_xy_m, dtype=float), axis=0)
    return np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])


def _u(traj: Trajectory, time_s: float) -> float:
    return min(max((time_s - traj.start_time_s) / traj.time_step_s, 0.0), float(traj.num_points - 1))


def arc_and_speed_at(traj: Trajectory, time_s: float) -> tuple[float, float]:
    """Arc length along the trajectory's path and its speed at ``time_s`` (clamped to its span)."""
    cum = _arc(traj)
    n = traj.num_points
    if n < 2:
        return 0.0, float(traj.speeds_mps[0]) if traj.speeds_mps is not None else 0.0
    u = _u(traj, time_s)
    j = min(math.floor(u), n - 2)
    frac = u - j
    s = float(cum[j] + frac * (cum[j + 1] - cum[j]))
    if traj.speeds_mps is not None:
        speed = float(traj.speeds_mps[j] + frac * (traj.speeds_mps[j + 1] - traj.speeds_mps[j]))
    else:
        speed = float(cum[j + 1] - cum[j]) / traj.time_step_s
    return s, max(speed, 0.0)


def point_at_arc(traj: Trajectory, s_m: float, fallback_heading_rad: float) -> tuple[float, float, float]:
    """(x, y, heading) at arc length ``s_m`` along the trajectory's path (clamped to it)."""
    pts = np.asarray(traj.points_xy_m, dtype=float)
    cum = _arc(traj)
    if len(pts) < 2 or cum[-1] <= _EPS:
        return float(pts[-1, 0]), float(pts[-1, 1]), fallback_heading_rad
    s = min(max(s_m, 0.0), float(cum[-1]))
    j = int(np.searchsorted(cum, s, side="right") - 1)
    j = min(max(j, 0), len(pts) - 2)
    while j > 0 and cum[j + 1] - cum[j] <= _EPS:      # a segment that does not move has no direction
        j -= 1
    seg = cum[j + 1] - cum[j]
    frac = (s - cum[j]) / seg if seg > _EPS else 0.0
    p = pts[j] + min(max(frac, 0.0), 1.0) * (pts[j + 1] - pts[j])
    d = pts[j + 1] - pts[j]
    heading = math.atan2(float(d[1]), float(d[0])) if seg > _EPS else fallback_heading_rad
    return float(p[0]), float(p[1]), heading


def stop_distance_m(speed_mps: float, decel_mps2: float) -> float:
    return speed_mps * speed_mps / (2.0 * decel_mps2)


@dataclass(frozen=True)
class Assessment:
    """What a degraded vehicle should do at one step."""

    brake: Brake | None        # begin this manoeuvre now (None: keep following)
    reason: str                # REASON_DEGRADED_FOLLOW / REASON_JUNCTION_TOO_CLOSE / the brake's reason
    approaching: bool          # still before the junction (takes part in a host-wide MRM)


def assess(traj: Trajectory, now_s: float, step_length_s: float, junction: JunctionArea | None,
           cfg: DegradationConfig) -> Assessment:
    """Whether a degraded vehicle on ``traj`` at ``now_s`` must begin braking before the next step
    (at ``now_s + step_length_s``), and how."""
    s0, v0 = arc_and_speed_at(traj, now_s)
    cum = _arc(traj)
    a = cfg.comfortable_decel_mps2
    pts = np.asarray(traj.points_xy_m, dtype=float)
    x, y, heading = point_at_arc(traj, s0, 0.0)
    approaching = junction is not None and junction.approaching(x, y, heading)
    if approaching:
        inside = junction.contains(pts)
        j_now = math.floor(_u(traj, now_s))
        ahead = np.flatnonzero(inside[j_now + 1:])
        if ahead.size and inside[-1]:       # enters the junction, ends before leaving it
            first_in = j_now + 1 + int(ahead[0])
            stop_s = float(cum[first_in - 1]) - cfg.stop_margin_m
            room = stop_s - s0
            if room <= stop_distance_m(v0, a) + v0 * step_length_s + _EPS:
                need = stop_distance_m(v0, 1.0) / room if room > _EPS else math.inf
                if v0 <= _EPS:
                    need = 0.0
                decel = max(a, need)
                if decel > cfg.max_decel_mps2:
                    return Assessment(None, REASON_JUNCTION_TOO_CLOSE, approaching)
                return Assessment(Brake(REASON_MRM_BEFORE_JUNCTION, now_s, s0, v0, decel, max(stop_s, s0)),
                                  REASON_MRM_BEFORE_JUNCTION, approaching)
            return Assessment(None, REASON_DEGRADED_FOLLOW, approaching)
    end_s = float(cum[-1])
    if end_s - s0 <= stop_distance_m(v0, a) + v0 * step_length_s + _EPS:
        # the path is the space the planner gave the vehicle: it stops within it, harder than
        # comfortable when its trajectory itself ends sooner than a comfortable stop
        decel = max(a, _decel_to_stop(v0, end_s - s0))
        return Assessment(Brake(REASON_MRM_PATH_END, now_s, s0, v0, decel, max(end_s, s0)),
                          REASON_MRM_PATH_END, approaching)
    return Assessment(None, REASON_DEGRADED_FOLLOW, approaching)


def _decel_to_stop(speed_mps: float, room_m: float) -> float:
    """The deceleration that stops from ``speed_mps`` within ``room_m`` (0 at standstill)."""
    if speed_mps <= _EPS:
        return 0.0
    return stop_distance_m(speed_mps, 1.0) / max(room_m, _EPS)


def brake_with_host(traj: Trajectory, now_s: float, junction: JunctionArea | None,
                    cfg: DegradationConfig) -> Brake | None:
    """The manoeuvre of an approaching vehicle that brakes because another vehicle of its host does:
    comfortable braking within its path (harder if the path is shorter), and before the junction
    when its trajectory enters it without leaving it, up to ``max_decel_mps2``. None when it can no
    longer stop before that junction below ``max_decel_mps2``: it keeps its verified trajectory."""
    s0, v0 = arc_and_speed_at(traj, now_s)
    cum = _arc(traj)
    end_s = float(cum[-1])
    decel = max(cfg.comfortable_decel_mps2, _decel_to_stop(v0, end_s - s0))
    stop_s = end_s
    if junction is not None:
        inside = junction.contains(np.asarray(traj.points_xy_m, dtype=float))
        j_now = math.floor(_u(traj, now_s))
        ahead = np.flatnonzero(inside[j_now + 1:])
        if ahead.size and inside[-1]:
            entry_s = float(cum[j_now + int(ahead[0])]) - cfg.stop_margin_m
            need = _decel_to_stop(v0, entry_s - s0) if entry_s > s0 else math.inf
            if need > cfg.max_decel_mps2:
                return None
            stop_s, decel = min(stop_s, entry_s), max(decel, need)
    return Brake(REASON_MRM_WITH_HOST, now_s, s0, v0, decel, max(stop_s, s0))


def brake_command(vehicle_id: str, step: int, target_time_s: float, traj: Trajectory, brake: Brake,
                  fallback_heading_rad: float = 0.0) -> VehicleCommand:
    """The MODE_TRAJECTORY command of ``brake`` at ``target_time_s``: a point on the path."""
    s, speed = brake.arc_at(target_time_s)
    x, y, heading = point_at_arc(traj, s, fallback_heading_rad)
    return VehicleCommand(vehicle_id=vehicle_id, step=step, mode=MODE_TRAJECTORY, x_m=x, y_m=y,
                          heading_rad=heading, speed_mps=speed, plan_id=traj.plan_id, reason=brake.reason)
