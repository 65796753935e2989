"""Where the vehicles will be when a plan takes effect (``lead_steps``; pure, no ROS).

In lockstep the simulation waits for the plan of a planning step, so a plan can start at the
states it was planned from. In realtime the simulation goes on during the query: a plan of the
states of step k reaches the executors a few steps later, and until then every vehicle follows
its trajectory of the previous plan. A plan that started at step k would then move each vehicle
back or forth by the distance between the two plans over the query's latency (measured
at 4-lane MedD in realtime: jumps of several metres, which the bridge rejected, SUMO
then drove the vehicles, and they collided).

So with ``lead_steps`` = L the planner plans from step k + L: each vehicle that is on its last
published trajectory (within ``on_plan_tol_m`` of it at step k) is placed where that trajectory
has it at k + L, with its heading and speed there; the plan's trajectories start at k + L, and the
executors switch to them then (``vehicle_agents.executor``), at the very point the previous
trajectory reaches. Every vehicle then moves along one verified plan at a time and, when plans
arrive within L steps, without a jump. A vehicle that is not on a trajectory (SUMO drove it: new,
released, or a fallback to SUMO) is predicted straight on as SUMO's car-following drives it; it
reaches the plan's start point only as far as SUMO drives it so, and where it does not, its
first planned step makes up the difference (a jump the metrics see).

How SUMO drives it: Krauss, with SUMO's defaults (as the seed asks): each step a driver speeds
up by up to ``SUMO_ACCEL_MPS2`` dt, to at most the lane's limit and its safe speed behind the
vehicle ahead on its lane (``handover.krauss_safe_speed_mps`` with tau 1 s and minGap 2.5 m), and
then dawdles, slowing by a random share of sigma x accel x dt (sigma 0.5: 0 to 0.13 m/s a step).
A vehicle SUMO has driven since it entered (no plan has had it yet) whose last acceleration is
within that dawdle of driving on is predicted so: the dawdle's mean taken off every step, its
leader where that leader will be (on its plan, or straight on). Every other vehicle keeps its
last acceleration.

Why: with the last acceleration for every vehicle, one step's dawdle
is extrapolated over the whole lead, the first plan of a new vehicle starts 0.1-0.25 m off,
and its first step on it is a speed jump of 1-2.5 m/s: every abrupt deceleration of a recorded
realtime run at 4-lane MedD was such a step. With this prediction there were none in two 60 s
runs at 4-lane MedD (27-31 before) and 0, 0 and 3 in three 90 s runs at 8-lane MaxD (182-211
before); lockstep has none.
The vehicles SUMO drives again after a plan (queued ones) keep their last acceleration:
predicted by Krauss too, they left 5 and 7 vehicles unresolved in two 90 s runs at 8-lane MaxD,
against 0-1 in five.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from collections.abc import Set as AbstractSet
from dataclasses import dataclass

from dsip_ros import types as t
from planner_node.intake.handover import SUMO_DECEL_MPS2, krauss_safe_speed_mps

ON_PLAN_TOL_M = 0.5     # a vehicle this close to its trajectory's point at the states' time follows it
SUMO_ACCEL_MPS2 = 2.6           # SUMO's default passenger car: accel ...
SUMO_EMERGENCY_DECEL_MPS2 = 9.0  # ... and emergency deceleration
SUMO_SIGMA = 0.5                 # ... and Krauss driver imperfection (dawdling) ...
SUMO_VTYPE_TAU_S = 1.0           # ... and the scenario's vType's tau and minGap (SUMO's defaults)
SUMO_VTYPE_MIN_GAP_M = 2.5
LEADER_LATERAL_M = 1.0           # the vehicle ahead on the lane: within this of the heading line


@dataclass(frozen=True)
class LeadPrediction:
    """The states at the plan's start (same step number, time moved on) and how each was found."""

    snapshot: t.StateSnapshot
    on_plan: tuple[str, ...] = ()       # placed on their last published trajectory
    straight: tuple[str, ...] = ()      # predicted straight on at their speed


def _at(state: t.VehicleState, traj: t.Trajectory | None, time_s: float, lead_steps: int,
        tol_m: float) -> t.VehicleState | None:
    """``state`` moved to ``traj``'s point ``lead_steps`` after ``time_s``, or None when the
    trajectory does not cover both times on its grid or the vehicle is farther than ``tol_m``
    from its point at ``time_s``."""
    if traj is None or traj.time_step_s <= 0:
        return None
    u = (time_s - traj.start_time_s) / traj.time_step_s
    k0 = round(u)
    k1 = k0 + lead_steps
    if abs(u - k0) > 1e-6 or k0 < 0 or k1 > traj.num_points - 1:
        return None
    p0, p1 = traj.points_xy_m[k0], traj.points_xy_m[k1]
    if not math.hypot(p0[0] - state.x_m, p0[1] - state.y_m) <= tol_m:
        return None
    seg = max(k1, 1)            # the step that ends at k1 (the first one at k1 = 0)
    if traj.num_points < 2 and (traj.headings_rad is None or traj.speeds_mps is None):
        return None
    dx = traj.points_xy_m[seg][0] - traj.points_xy_m[seg - 1][0]
    dy = traj.points_xy_m[seg][1] - traj.points_xy_m[seg - 1][1]
    heading = float(traj.headings_rad[k1]) if traj.headings_rad is not None else math.atan2(dy, dx)
    speed = (float(traj.speeds_mps[k1]) if traj.speeds_mps is not None
             else math.hypot(dx, dy) / traj.time_step_s)
    return dataclasses.replace(state, x_m=float(p1[0]), y_m=float(p1[1]), heading_rad=heading,
                               speed_mps=speed)


def _straight_on(state: t.VehicleState, lead_steps: int, step_s: float, limit_mps: float = math.inf,
                 leader: Callable[[int], tuple[float, float, float]] | None = None,
                 leader_length_m: float = 0.0) -> t.VehicleState:
    """Straight along the heading as SUMO drives it (see the module docstring): when its last
    acceleration is within one step's dawdle of driving on (and a limit is known), Krauss's
    expected speed under ``limit_mps`` and behind ``leader`` (step j -> its front bumper x, y and
    speed at the start of step j; None: nothing ahead), else keeping that acceleration (bounded
    to what SUMO's passenger cars do); stepped as SUMO steps (each step moves by the speed at its end)."""
    if not state.is_finite():
        return state
    a = min(max(state.accel_mps2, -SUMO_EMERGENCY_DECEL_MPS2), SUMO_ACCEL_MPS2)
    v, d = max(state.speed_mps, 0.0), 0.0
    ux, uy = math.cos(state.heading_rad), math.sin(state.heading_rad)
    dawdle_mps = SUMO_SIGMA * SUMO_ACCEL_MPS2 * step_s        # the most a driver dawdles in a step
    krauss = math.isfinite(limit_mps) and a >= -dawdle_mps / step_s - 1e-9 and v <= limit_mps
    for j in range(lead_steps):
        if krauss:
            v_next = min(v + SUMO_ACCEL_MPS2 * step_s, limit_mps)
            if leader is not None:
                lx, ly, lv = leader(j)
                gap = (lx - state.x_m) * ux + (ly - state.y_m) * uy - d - leader_length_m
                v_next = min(v_next, krauss_safe_speed_mps(gap, lv, SUMO_VTYPE_TAU_S, SUMO_DECEL_MPS2,
                                                            SUMO_VTYPE_MIN_GAP_M))
            v = max(v_next - dawdle_mps / 2, v - SUMO_EMERGENCY_DECEL_MPS2 * step_s, 0.0)
        else:
            v = max(v + a * step_s, 0.0)
        d += v * step_s
    return dataclasses.replace(state, x_m=state.x_m + d * ux, y_m=state.y_m + d * uy, speed_mps=v)


def _leader(st: t.VehicleState, lane: Sequence[t.VehicleState]) -> t.VehicleState | None:
    """The nearest vehicle of ``lane`` ahead of ``st`` along its heading, within
    ``LEADER_LATERAL_M`` of that line; None when there is none."""
    ux, uy = math.cos(st.heading_rad), math.sin(st.heading_rad)
    best, best_ahead = None, math.inf
    for other in lane:
        if other.id == st.id or not other.is_finite():
            continue
        dx, dy = other.x_m - st.x_m, other.y_m - st.y_m
        ahead = dx * ux + dy * uy
        if 0.0 < ahead < best_ahead and abs(dy * ux - dx * uy) <= LEADER_LATERAL_M:
            best, best_ahead = other, ahead
    return best


def _in_effect(history: Sequence[tuple[float, Mapping[str, t.Trajectory]]], vid: str,
               time_s: float) -> t.Trajectory | None:
    """The trajectory ``vid`` follows at ``time_s``: the one of the newest plan that has started
    by then, None when that plan leaves the vehicle out (or no plan has started)."""
    for start_s, trajs in reversed(history):
        if start_s <= time_s + 1e-6:
            return trajs.get(vid)
    return None


def predict_at_start(snapshot: t.StateSnapshot, history: Sequence[tuple[float, Mapping[str, t.Trajectory]]],
                     lead_steps: int, step_s: float, on_plan_tol_m: float = ON_PLAN_TOL_M,
                     lane_limits_mps: Mapping[str, float] | None = None,
                     never_planned: AbstractSet[str] = frozenset()) -> LeadPrediction:
    """Every vehicle of ``snapshot`` ``lead_steps`` steps of ``step_s`` later (see the module
    docstring). ``history``: the published plans, oldest first, as (start time, trajectories by
    vehicle id). A vehicle that is on the trajectory it follows now (within ``on_plan_tol_m``) is
    placed where the trajectory it will follow then has it (with a lead of more than one planning
    period, a plan not started yet takes over on the way, at the point the current one reaches);
    the others go straight on: those in ``never_planned`` as SUMO's Krauss drives them, under
    their lane's limit from ``lane_limits_mps`` (lane id -> m/s; a lane not in it: their last
    acceleration) and behind their leader, the rest at their last acceleration. ``lead_steps`` 0
    returns the snapshot as it is."""
    if lead_steps < 0:
        raise ValueError(f"lead_steps must be >= 0, got {lead_steps}")
    if not (math.isfinite(step_s) and step_s > 0):
        raise ValueError(f"step_s must be a positive number of seconds, got {step_s}")
    if lead_steps == 0:
        return LeadPrediction(snapshot)
    ahead_s = lead_steps * step_s
    t0, t1 = snapshot.time_s, snapshot.time_s + ahead_s
    following = {st.id for st in snapshot.vehicles
                 if _at(st, _in_effect(history, st.id, t0), t0, 0, on_plan_tol_m) is not None}
    by_lane: dict[str, list[t.VehicleState]] = {}
    for st in snapshot.vehicles:
        by_lane.setdefault(st.lane_id, []).append(st)

    def track(st: t.VehicleState) -> Callable[[int], tuple[float, float, float]]:
        """Where ``st`` is at the start of step j: on the plans it follows, else straight on at
        its speed and acceleration (a leader's own leader is not looked at)."""
        def at(j: int) -> tuple[float, float, float]:
            if j == 0:
                return st.x_m, st.y_m, max(st.speed_mps, 0.0)
            if st.id in following:
                time_s = t0 + j * step_s
                traj = _in_effect(history, st.id, time_s)
                there = _at(st, traj, time_s, 0, math.inf) if traj is not None else None
                if there is not None:
                    return there.x_m, there.y_m, there.speed_mps
            there = _straight_on(st, j, step_s)
            return there.x_m, there.y_m, there.speed_mps
        return at

    on_plan, straight, out = [], [], []
    for st in snapshot.vehicles:
        moved = None
        if st.id in following:
            later = _in_effect(history, st.id, t1)
            moved = _at(st, later, t1, 0, math.inf) if later is not None else None
        if moved is not None:
            on_plan.append(st.id)
        else:
            if st.id in never_planned and lane_limits_mps is not None:
                limit = lane_limits_mps.get(st.lane_id, math.inf)
                ahead = _leader(st, by_lane.get(st.lane_id, ()))
                moved = _straight_on(st, lead_steps, step_s, limit, None if ahead is None else track(ahead),
                                     0.0 if ahead is None else ahead.length_m)
            else:
                moved = _straight_on(st, lead_steps, step_s)
            straight.append(st.id)
        out.append(moved)
    return LeadPrediction(
        snapshot=dataclasses.replace(snapshot, time_s=t1, vehicles=tuple(out)),
        on_plan=tuple(on_plan), straight=tuple(straight))
