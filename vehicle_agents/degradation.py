"""Safe degradation without a fresh verified plan: the minimal-risk manoeuvre (pure core).

An executor host is *degraded* when its newest verified plan is older than ``fresh_plan_s``
(plans come every 0.4 s; lost, delayed, refused or rejected plans, or a planner that is down).

1. Every vehicle keeps following its last verified trajectory while it covers the time asked:
   the trajectories of one plan were verified against each other for the whole horizon, at the
   same times, so following them in time keeps the vehicles apart.
2. The minimal-risk manoeuvre (MRM) brakes the whole host *in plan time*: from one step on,
   every vehicle follows its own verified trajectory not at the clock's time ``t`` but at a plan
   time ``tau(t)`` that slows to a halt (``TimeWarp``: ``tau' = 1 - b (t - t0)`` down to 0).
   Every vehicle then moves along its own path (its lane) and, at every instant, all of them
   stand where their verified trajectories have them at one common time ``tau``: a configuration
   the planner verified. No vehicle ever gets ahead of its plan (which braking harder than the
   plan at a fixed rate would) and none stays behind its leader's plan while its follower keeps
   to its own (which braking some vehicles and not others would). The manoeuvre ends in a
   standstill at ``tau_stop = t0 + 1 / (2 b)``, held until a fresh plan arrives.
3. When: as late as is still comfortable. Each vehicle gives the latest plan time its trajectory
   may be frozen at (``deadline``): the end of its trajectory (``mrm_path_end``), or, for a
   vehicle before the junction whose trajectory enters the junction but ends before leaving it,
   ``stop_margin_m`` before the junction (``mrm_before_junction``): no vehicle enters the
   junction on a trajectory that does not cover its crossing. The host's earliest deadline
   ``D`` and the fastest planned speed ``v`` give the rate: a vehicle at speed ``v(tau)`` brakes
   at ``v(tau) b`` (plus its planned acceleration, scaled by ``tau'^2``), so ``b =
   comfortable_decel / v`` stops within ``v / (2 comfortable_decel)`` of plan time; the
   manoeuvre starts at the first step where waiting one more step would need more, harder up to
   ``max_decel_mps2`` when the deadline is closer. A vehicle already closer to the junction than
   that (it cannot stop before it) no longer sets a deadline: it goes on into the junction with
   the others in plan time (counted, ``junction_too_close``). The vehicle whose deadline set the
   manoeuvre is counted under its reason, the others under ``mrm_with_host``.

Vehicles without a trajectory (none yet, withdrawn by the newest plan) are SUMO's, as with a fresh
plan. Why not hand every degraded vehicle to SUMO: SUMO's car-following drives a vehicle at the
speed limit into the junction with no knowledge of the crossing trajectories the planner booked;
slowing everyone along the verified plan can only give way. The MRM's commands are ordinary
MODE_TRAJECTORY commands (moveToXY along the path), with the reason in the command.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from dsip_ros.types import Trajectory

REASON_DEGRADED_FOLLOW = "degraded_follow"     # no fresh plan: following the last verified trajectory
REASON_MRM_PATH_END = "mrm_path_end"           # its trajectory's end set the host's manoeuvre
REASON_MRM_BEFORE_JUNCTION = "mrm_before_junction"   # ... its stop before a junction it cannot cross
REASON_MRM_WITH_HOST = "mrm_with_host"         # braking in plan time with the rest of its host
REASON_JUNCTION_TOO_CLOSE = "junction_too_close"   # cannot stop before the junction: goes on into it
DEGRADATION_REASONS = (REASON_DEGRADED_FOLLOW, REASON_MRM_PATH_END, REASON_MRM_BEFORE_JUNCTION,
                       REASON_MRM_WITH_HOST, REASON_JUNCTION_TOO_CLOSE)
MRM_REASONS = (REASON_MRM_PATH_END, REASON_MRM_BEFORE_JUNCTION, REASON_MRM_WITH_HOST)

_EPS = 1e-9


@dataclass(frozen=True)
class DegradationConfig:
    """When a host is degraded, and how its vehicles brake."""

    fresh_plan_s: float = 1.0             # a newest verified plan older than this: degraded
    comfortable_decel_mps2: float = 3.0   # the MRM's braking of the fastest vehicle
    max_decel_mps2: float = 6.0           # at most this when a deadline is close (abrupt is 9 m/s^2)
    stop_margin_m: float = 1.0            # stop this far before the junction
    # the rate is set for vehicles at least this fast (a host of standing vehicles brakes at once)
    min_reference_speed_mps: float = 1.0

    def __post_init__(self) -> None:
        for name in ("fresh_plan_s", "comfortable_decel_mps2", "max_decel_mps2", "min_reference_speed_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        if self.max_decel_mps2 < self.comfortable_decel_mps2:
            raise ValueError(f"max_decel_mps2 ({self.max_decel_mps2}) must be at least "
                             f"comfortable_decel_mps2 ({self.comfortable_decel_mps2})")
        if not (math.isfinite(self.stop_margin_m) and self.stop_margin_m >= 0):
            raise ValueError(f"stop_margin_m must be a finite number >= 0, got {self.stop_margin_m}")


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
class TimeWarp:
    """The host's manoeuvre: from ``start_time_s`` on, plan time runs at ``tau' = 1 - rate (t - t0)``
    down to 0, so every vehicle brakes along its verified trajectory to a standstill at plan time
    ``stop_plan_time_s``. ``reason`` and ``vehicle_id``: the deadline that set it."""

    start_time_s: float
    rate_per_s: float
    reason: str = REASON_MRM_WITH_HOST
    vehicle_id: str = ""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_time_s) and math.isfinite(self.rate_per_s) and self.rate_per_s > 0):
            raise ValueError(f"a time warp needs a finite start and a positive rate, got "
                             f"{self.start_time_s}, {self.rate_per_s}")

    @property
    def stop_plan_time_s(self) -> float:
        return self.start_time_s + 0.5 / self.rate_per_s

    def plan_time(self, time_s: float) -> tuple[float, float]:
        """(plan time, its rate d tau / d t) at clock time ``time_s``."""
        tau = max(time_s - self.start_time_s, 0.0)
        tc = min(tau, 1.0 / self.rate_per_s)
        return (self.start_time_s + tc - 0.5 * self.rate_per_s * tc * tc,
                max(1.0 - self.rate_per_s * tau, 0.0))


def _arc(traj: Trajectory) -> np.ndarray:
    d = np.diff(np.asarray(traj.points_xy_m, dtype=float), axis=0)
    return np.concatenate([[0.0], np.cumsum(np.hypot(d[:, 0], d[:, 1]))])


def _u(traj: Trajectory, time_s: float) -> float:
    return min(max((time_s - traj.start_time_s) / traj.time_step_s, 0.0), float(traj.num_points - 1))


def end_time_s(traj: Trajectory) -> float:
    return traj.start_time_s + traj.time_step_s * (traj.num_points - 1)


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


def max_speed_from(traj: Trajectory, time_s: float) -> float:
    """The fastest the trajectory goes from ``time_s`` on (m/s)."""
    if traj.num_points < 2:
        return 0.0
    j = min(math.floor(_u(traj, time_s)), traj.num_points - 2)
    if traj.speeds_mps is not None:
        return float(np.max(traj.speeds_mps[j:]))
    return float(np.max(np.diff(_arc(traj))[j:])) / traj.time_step_s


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


def _time_at_arc(traj: Trajectory, s_m: float) -> float:
    """The first time the trajectory reaches arc length ``s_m`` (its end time if never)."""
    cum = _arc(traj)
    j = int(np.searchsorted(cum, s_m, side="left"))
    if j >= len(cum):
        return end_time_s(traj)
    if j == 0:
        return traj.start_time_s
    seg = cum[j] - cum[j - 1]
    frac = (s_m - cum[j - 1]) / seg if seg > _EPS else 1.0
    return traj.start_time_s + traj.time_step_s * (j - 1 + frac)


@dataclass(frozen=True)
class Deadline:
    """The latest plan time a vehicle's trajectory may be frozen at, and why (None: no limit but
    the end of the trajectory, which is then ``time_s``)."""

    time_s: float
    reason: str                 # REASON_MRM_PATH_END / REASON_MRM_BEFORE_JUNCTION
    junction_too_close: bool = False   # it enters a junction it cannot cross and can no longer stop


def deadline(traj: Trajectory, now_s: float, junction: JunctionArea | None,
             cfg: DegradationConfig) -> Deadline:
    """The deadline of a vehicle on ``traj`` at ``now_s`` (see the module's point 3)."""
    end = Deadline(end_time_s(traj), REASON_MRM_PATH_END)
    if junction is None or traj.num_points < 2:
        return end
    s0, v0 = arc_and_speed_at(traj, now_s)
    x, y, heading = point_at_arc(traj, s0 + 1e-3, 0.0)
    if not junction.approaching(x, y, heading):
        return end
    pts = np.asarray(traj.points_xy_m, dtype=float)
    inside = junction.contains(pts)
    j_now = math.floor(_u(traj, now_s))
    ahead = np.flatnonzero(inside[j_now + 1:])
    if not (ahead.size and inside[-1]):      # never enters, or enters and leaves: its end limits
        return end
    first_in = j_now + 1 + int(ahead[0])
    cum = _arc(traj)
    stop_s = float(cum[first_in - 1]) - cfg.stop_margin_m
    if stop_s - s0 < stop_distance_m(v0, cfg.max_decel_mps2) - _EPS:
        return Deadline(end.time_s, REASON_MRM_PATH_END, junction_too_close=True)
    return Deadline(min(_time_at_arc(traj, stop_s), end.time_s), REASON_MRM_BEFORE_JUNCTION)


def plan_warp(trajectories: Mapping[str, Trajectory], now_s: float, step_length_s: float,
              junction: JunctionArea | None, cfg: DegradationConfig) -> tuple[TimeWarp | None, set[str]]:
    """The host's manoeuvre if it must start at ``now_s`` (None: every vehicle can follow its
    trajectory one more step and still brake comfortably after), and the vehicles that are too
    close to a junction they cannot cross to stop before it."""
    earliest: tuple[float, str, str] | None = None
    v_ref = cfg.min_reference_speed_mps
    too_close: set[str] = set()
    for vid, traj in trajectories.items():
        d = deadline(traj, now_s, junction, cfg)
        if d.junction_too_close:
            too_close.add(vid)
        if earliest is None or d.time_s < earliest[0]:
            earliest = (d.time_s, d.reason, vid)
        v_ref = max(v_ref, max_speed_from(traj, now_s))
    if earliest is None:
        return None, too_close
    d_s, reason, vid = earliest
    rate_comfortable = cfg.comfortable_decel_mps2 / v_ref
    if now_s + step_length_s + 0.5 / rate_comfortable < d_s - _EPS:
        return None, too_close         # one more step on the trajectories still leaves a comfortable stop
    room = d_s - now_s
    rate = math.inf if room <= _EPS else max(rate_comfortable, 0.5 / room)
    rate = min(rate, cfg.max_decel_mps2 / v_ref)
    return TimeWarp(now_s, rate, reason, vid), too_close
