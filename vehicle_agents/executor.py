"""Pure trajectory execution: one vehicle's latest trajectory -> the command for the next step.

The seed (Section IV-B, Algorithm 1) executes a stored trajectory step by step: read the target
position for the time of the next simulation step, clip it to the map bounds, take the heading from
adjacent planned points, and move the vehicle there (TraCI ``moveToXY``) while it keeps its route.
The step-wise speed is the displacement between adjacent planned points divided by the step (eq. 19).

Fallback (our choice, stated): whenever there is no valid trajectory for the time asked (none yet,
stale past ``valid_until``, malformed, not covering that time) the command is ``MODE_SUMO``: the
vehicle is released to SUMO's own car-following and lane logic for that step, which keeps it on its
route and safe with respect to the vehicle ahead. The reason travels in the command.

Without a fresh verified plan (the host is degraded, ``vehicle_agents.degradation``) a vehicle
keeps its last verified trajectory and the host brakes all of them along theirs in plan time (the
minimal-risk manoeuvre) instead: ``degraded_commands``. A plan that arrives after its start and
would make a vehicle jump is refused for the whole host (``late_switch_refusal``).

No ROS imports; numbers in, :class:`~dsip_ros.types.VehicleCommand` out.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, Trajectory, VehicleCommand
from vehicle_agents.degradation import (
    REASON_DEGRADED_FOLLOW,
    REASON_JUNCTION_TOO_CLOSE,
    REASON_MRM_WITH_HOST,
    DegradationConfig,
    JunctionArea,
    TimeWarp,
    end_time_s,
    plan_warp,
)

# Fallback reasons (the ``reason`` field of a MODE_SUMO command).
REASON_NO_TRAJECTORY = "no_trajectory"
REASON_STALE = "stale"
REASON_MALFORMED = "malformed"
REASON_NOT_COVERED = "not_covered"
REASON_NO_MAP = "no_map"
REASON_CONTROLLER = "controller"   # a non-planner controller (fixed-time, sumo-unregulated)
# the newest plan leaves the vehicle out (the planner released it to SUMO or excluded it): an older
# plan's trajectory was verified against OLD trajectories of the others and must not be executed
REASON_NOT_IN_PLAN = "not_in_latest_plan"

FALLBACK_REASONS = (
    REASON_NO_TRAJECTORY, REASON_STALE, REASON_MALFORMED, REASON_NOT_COVERED, REASON_NO_MAP,
    REASON_CONTROLLER, REASON_NOT_IN_PLAN,
)

# Tolerance on times (floating point sums of 0.1 s steps), s.
_TIME_EPS_S = 1e-6


@dataclass(frozen=True)
class Bounds:
    """Map bounds the targets are clipped to, m."""

    min_x_m: float
    min_y_m: float
    max_x_m: float
    max_y_m: float

    def __post_init__(self) -> None:
        values = (self.min_x_m, self.min_y_m, self.max_x_m, self.max_y_m)
        if not all(math.isfinite(v) for v in values):
            raise ValueError(f"map bounds must be finite, got {values}")
        if self.min_x_m > self.max_x_m or self.min_y_m > self.max_y_m:
            raise ValueError(f"map bounds are empty: {values}")

    @classmethod
    def from_tuple(cls, bounds_m: tuple[float, float, float, float]) -> Bounds:
        return cls(*(float(b) for b in bounds_m))

    def clip(self, x_m: float, y_m: float) -> tuple[float, float, bool]:
        """Clipped point and whether clipping changed it."""
        cx = min(max(x_m, self.min_x_m), self.max_x_m)
        cy = min(max(y_m, self.min_y_m), self.max_y_m)
        return cx, cy, (cx != x_m or cy != y_m)


def trajectory_problem(traj: Trajectory, vehicle_id: str | None = None) -> str | None:
    """Why ``traj`` cannot be executed at all (None when it is well formed)."""
    if vehicle_id is not None and traj.vehicle_id != vehicle_id:
        return f"trajectory is for {traj.vehicle_id!r}, not {vehicle_id!r}"
    if not (math.isfinite(traj.time_step_s) and traj.time_step_s > 0):
        return f"time step {traj.time_step_s} is not a positive finite number"
    if not (math.isfinite(traj.start_time_s) and math.isfinite(traj.valid_until_s)):
        return "start_time or valid_until is not finite"
    if traj.num_points < 2 and traj.headings_rad is None:
        return "a single point without heading gives no direction"
    if not np.isfinite(traj.points_xy_m).all():
        return "points contain NaN or inf"
    for name in ("headings_rad", "speeds_mps"):
        arr = getattr(traj, name)
        if arr is not None and not np.isfinite(arr).all():
            return f"{name} contain NaN or inf"
    if traj.speeds_mps is not None and (traj.speeds_mps < 0).any():
        return "negative speeds"
    return None


@dataclass(frozen=True)
class Target:
    """The interpolated point of a trajectory at one time."""

    x_m: float
    y_m: float
    heading_rad: float
    speed_mps: float


def _interp_angle(a: float, b: float, frac: float) -> float:
    d = math.atan2(math.sin(b - a), math.cos(b - a))
    return math.atan2(math.sin(a + frac * d), math.cos(a + frac * d))


def target_at(traj: Trajectory, time_s: float, fallback_heading_rad: float = 0.0) -> Target | None:
    """The trajectory's target at ``time_s`` (linear interpolation); None when it does not cover it.

    Heading: the trajectory's own headings when it carries them, else the direction of the planned
    segment that contains ``time_s`` (the last segment at the final point); a segment that does not
    move keeps the direction of the previous moving one, and a trajectory that never moves keeps
    ``fallback_heading_rad`` (the vehicle's current heading). Speed: the trajectory's speeds when set,
    else that segment's length / time step (the seed's eq. 19).
    """
    u = (time_s - traj.start_time_s) / traj.time_step_s
    n = traj.num_points
    eps = _TIME_EPS_S / traj.time_step_s
    if u < -eps or u > (n - 1) + eps:
        return None
    u = min(max(u, 0.0), float(n - 1))
    pts = traj.points_xy_m
    if n == 1:
        heading = float(traj.headings_rad[0]) if traj.headings_rad is not None else fallback_heading_rad
        speed = float(traj.speeds_mps[0]) if traj.speeds_mps is not None else 0.0
        return Target(float(pts[0, 0]), float(pts[0, 1]), heading, speed)
    j = min(math.floor(u), n - 2)      # segment j: points j -> j + 1
    frac = u - j
    p = pts[j] + frac * (pts[j + 1] - pts[j])
    if traj.headings_rad is not None:
        heading = _interp_angle(float(traj.headings_rad[j]), float(traj.headings_rad[j + 1]), frac)
    else:
        heading = _segment_heading(pts, j, fallback_heading_rad)
    if traj.speeds_mps is not None:
        speed = float(traj.speeds_mps[j] + frac * (traj.speeds_mps[j + 1] - traj.speeds_mps[j]))
    else:
        seg = pts[j + 1] - pts[j]
        speed = math.hypot(float(seg[0]), float(seg[1])) / traj.time_step_s
    return Target(float(p[0]), float(p[1]), heading, speed)


_MOVING_EPS_M = 1e-6


def _segment_heading(pts: np.ndarray, j: int, fallback_heading_rad: float) -> float:
    """Direction of segment j, or of the closest earlier (then later) moving segment."""
    d = np.diff(pts, axis=0)
    moving = np.hypot(d[:, 0], d[:, 1]) > _MOVING_EPS_M
    if moving[j]:
        return math.atan2(float(d[j, 1]), float(d[j, 0]))
    earlier = np.flatnonzero(moving[:j])
    if earlier.size:
        k = int(earlier[-1])
        return math.atan2(float(d[k, 1]), float(d[k, 0]))
    later = np.flatnonzero(moving[j + 1:])
    if later.size:
        k = j + 1 + int(later[0])
        return math.atan2(float(d[k, 1]), float(d[k, 0]))
    return fallback_heading_rad


def fallback_command(vehicle_id: str, step: int, reason: str, plan_id: int = 0) -> VehicleCommand:
    """MODE_SUMO: hand the vehicle to SUMO's car-following for this step."""
    return VehicleCommand(vehicle_id=vehicle_id, step=step, mode=MODE_SUMO, plan_id=plan_id, reason=reason)


def command_for_step(
    vehicle_id: str,
    step: int,
    target_time_s: float,
    trajectory: Trajectory | None,
    bounds: Bounds | None,
    current_heading_rad: float = 0.0,
) -> VehicleCommand:
    """The command that moves ``vehicle_id`` to its planned point at ``target_time_s``.

    ``step`` is the simulation step the command is executed in (the answer to the states of step
    ``step - 1``); ``target_time_s`` is the simulation time at the end of that step.
    """
    if trajectory is None:
        return fallback_command(vehicle_id, step, REASON_NO_TRAJECTORY)
    problem = trajectory_problem(trajectory, vehicle_id)
    if problem is not None:
        return fallback_command(vehicle_id, step, f"{REASON_MALFORMED}: {problem}", trajectory.plan_id)
    if target_time_s > trajectory.valid_until_s + _TIME_EPS_S:
        return fallback_command(vehicle_id, step, REASON_STALE, trajectory.plan_id)
    target = target_at(trajectory, target_time_s, current_heading_rad)
    if target is None:
        return fallback_command(vehicle_id, step, REASON_NOT_COVERED, trajectory.plan_id)
    if bounds is None:
        return fallback_command(vehicle_id, step, REASON_NO_MAP, trajectory.plan_id)
    x, y, _ = bounds.clip(target.x_m, target.y_m)
    return VehicleCommand(
        vehicle_id=vehicle_id, step=step, mode=MODE_TRAJECTORY, x_m=x, y_m=y,
        heading_rad=target.heading_rad, speed_mps=target.speed_mps, plan_id=trajectory.plan_id,
    )


def reason_key(reason: str) -> str:
    """The counting key of a fallback reason ("malformed: ..." -> "malformed")."""
    return reason.split(":", 1)[0]


class VehicleExecutor:
    """The executor state of one vehicle: its latest trajectory, and what it last did.

    A plan takes effect at its trajectories' start time. In lockstep that is the time of the states
    it was planned from, so a new trajectory is used from the next step on. A planner that plans
    ahead (``lead_steps``, realtime) starts its trajectories where the vehicle will be when the plan
    takes effect, so the newest trajectory waits as ``pending`` until then and the current one is
    followed up to it: every vehicle moves along one verified plan at a time, without the jump a
    switch to a plan of an earlier start would make. A newer plan that leaves the vehicle out
    likewise drops its trajectory at that plan's start.

    Mutable by design (it lives as long as its vehicle); the decisions are the pure functions above.
    """

    def __init__(self, vehicle_id: str) -> None:
        self.vehicle_id = vehicle_id
        self.trajectory: Trajectory | None = None
        self.pending: Trajectory | None = None     # the newest plan's trajectory, before its start
        self.pending_withdrawal: tuple[int, float] | None = None   # (plan id, its start time)
        self.commands_sent = 0
        self.fallbacks = 0
        self.late_switches = 0       # trajectories taken on more than a step after their start
        self.last_reason = ""
        self.withdrawn_by_plan = 0   # id of the plan that left this vehicle out (0: none)
        # the last MODE_TRAJECTORY command: where the vehicle goes without a new trajectory
        self.last_command: VehicleCommand | None = None

    def _newest_plan_id(self) -> int:
        """The newest plan that decided for this vehicle (a trajectory or leaving it out)."""
        ids = [tr.plan_id for tr in (self.trajectory, self.pending) if tr is not None]
        if self.pending_withdrawal is not None:
            ids.append(self.pending_withdrawal[0])
        return max(ids, default=self.withdrawn_by_plan or -1)

    def offer(self, trajectory: Trajectory) -> bool:
        """Keep ``trajectory`` when it is at least as new as what this vehicle has (by plan id);
        it is used from its start time on (``command``)."""
        if trajectory.vehicle_id != self.vehicle_id:
            return False
        if trajectory.plan_id < self._newest_plan_id():
            return False
        self.pending = trajectory
        self.pending_withdrawal = None
        return True

    def withdraw(self, plan_id: int, at_time_s: float = -math.inf) -> bool:
        """Plan ``plan_id``, which takes effect at ``at_time_s``, has no (valid) trajectory for this
        vehicle: from then on, drop any older one.

        Each plan is verified as a whole, so a trajectory of an older plan is not safe to execute
        next to the newer trajectories of the others. Returns True when a trajectory will be
        dropped (a pending one of an older plan is dropped at once: it never took effect)."""
        if self._newest_plan_id() >= plan_id or (self.trajectory is None and self.pending is None):
            return False
        self.pending = None
        self.pending_withdrawal = (plan_id, at_time_s)
        return True

    def _take_effect(self, target_time_s: float) -> None:
        """Apply the pending trajectory or withdrawal whose start time ``target_time_s`` has reached."""
        p = self.pending
        if p is not None and target_time_s >= p.start_time_s - _TIME_EPS_S:
            if target_time_s > p.start_time_s + p.time_step_s + _TIME_EPS_S:
                self.late_switches += 1
            self.trajectory, self.pending = p, None
            self.withdrawn_by_plan = 0
        w = self.pending_withdrawal
        if w is not None and target_time_s >= w[1] - _TIME_EPS_S:
            self.pending_withdrawal = None
            if self.trajectory is not None and self.trajectory.plan_id < w[0]:
                self.trajectory = None
                self.withdrawn_by_plan = w[0]

    def command(
        self, step: int, target_time_s: float, bounds: Bounds | None, current_heading_rad: float = 0.0
    ) -> VehicleCommand:
        """The command of a host with a fresh verified plan."""
        self._take_effect(target_time_s)
        if self.trajectory is None and self.withdrawn_by_plan:
            cmd = fallback_command(self.vehicle_id, step, REASON_NOT_IN_PLAN, self.withdrawn_by_plan)
        else:
            cmd = command_for_step(
                self.vehicle_id, step, target_time_s, self.trajectory, bounds, current_heading_rad
            )
        return self._sent(cmd)

    def _sent(self, cmd: VehicleCommand) -> VehicleCommand:
        self.commands_sent += 1
        if cmd.mode == MODE_SUMO:
            self.fallbacks += 1
        self.last_reason = cmd.reason
        self.last_command = cmd if cmd.mode == MODE_TRAJECTORY else None
        return cmd

    # --- degraded: no fresh verified plan (vehicle_agents.degradation) -----------------------------
    def degraded_trajectory(self, target_time_s: float) -> Trajectory | None:
        """The trajectory a degraded host may keep this vehicle on (well formed), or None."""
        self._take_effect(target_time_s)
        tr = self.trajectory
        if tr is None or trajectory_problem(tr, self.vehicle_id) is not None:
            return None
        return tr

    def degraded_command(self, step: int, target_time_s: float, bounds: Bounds | None,
                         current_heading_rad: float, warp: TimeWarp | None, reason: str) -> VehicleCommand:
        """The command of a degraded host: the trajectory's point at ``target_time_s`` (no
        manoeuvre yet) or at the warp's plan time, with ``reason``; else the fallback
        ``command_for_step`` gives."""
        tr = self.trajectory
        if tr is None and self.withdrawn_by_plan:
            return self._sent(fallback_command(self.vehicle_id, step, REASON_NOT_IN_PLAN,
                                               self.withdrawn_by_plan))
        if warp is None or tr is None or bounds is None:
            cmd = command_for_step(self.vehicle_id, step, target_time_s, tr, bounds, current_heading_rad)
            if cmd.mode == MODE_TRAJECTORY:
                cmd = replace(cmd, reason=reason)
            return self._sent(cmd)
        tau, rate = warp.plan_time(target_time_s)
        tau = min(max(tau, tr.start_time_s), end_time_s(tr))
        target = target_at(tr, tau, current_heading_rad)
        assert target is not None          # tau is within the trajectory's span
        x, y, _ = bounds.clip(target.x_m, target.y_m)
        return self._sent(VehicleCommand(
            vehicle_id=self.vehicle_id, step=step, mode=MODE_TRAJECTORY, x_m=x, y_m=y,
            heading_rad=target.heading_rad, speed_mps=target.speed_mps * rate, plan_id=tr.plan_id,
            reason=reason,
        ))


def _covers(tr: Trajectory, time_s: float) -> bool:
    return time_s <= tr.valid_until_s + _TIME_EPS_S and target_at(tr, time_s) is not None


class HostManoeuvre:
    """The degraded state of one host: the time warp under way (None: its vehicles follow their
    trajectories in time) and the vehicles too close to a junction to stop before it. Reset when
    a fresh plan arrives."""

    def __init__(self) -> None:
        self.warp: TimeWarp | None = None
        self.too_close: set[str] = set()

    def reset(self) -> None:
        self.warp = None
        self.too_close = set()


def degraded_commands(
    executors: dict[str, VehicleExecutor], headings: dict[str, float], step: int, now_s: float,
    step_length_s: float, bounds: Bounds | None, junction: JunctionArea | None, cfg: DegradationConfig,
    manoeuvre: HostManoeuvre,
) -> list[VehicleCommand]:
    """The commands of every vehicle of a degraded host for ``step`` (target ``now_s + step_length_s``).

    Until the host must brake (``degradation.plan_warp``) every vehicle follows its trajectory in
    time; from then on all of them follow theirs in the manoeuvre's plan time (``TimeWarp``), so
    they stand, at every step, where the verified plan has them at one common time.
    """
    target_time_s = now_s + step_length_s
    trajs: dict[str, Trajectory] = {}
    for vid in headings:
        ex = executors.get(vid)
        if ex is None:
            continue
        tr = ex.degraded_trajectory(target_time_s)
        if tr is not None and (manoeuvre.warp is not None or _covers(tr, target_time_s)):
            trajs[vid] = tr
    if manoeuvre.warp is None:
        manoeuvre.warp, manoeuvre.too_close = plan_warp(trajs, now_s, step_length_s, junction, cfg)
    warp = manoeuvre.warp
    cmds = []
    for vid, heading in headings.items():
        ex = executors.get(vid)
        if ex is None:
            continue
        if vid in manoeuvre.too_close:
            reason = REASON_JUNCTION_TOO_CLOSE
        elif warp is None:
            reason = REASON_DEGRADED_FOLLOW
        else:
            reason = warp.reason if vid == warp.vehicle_id else REASON_MRM_WITH_HOST
        cmds.append(ex.degraded_command(step, target_time_s, bounds, heading,
                                        warp if vid in trajs else None, reason))
    return cmds


# --- a plan that arrives after its start ----------------------------------------------------------
REASON_LATE_JUMP = "late_jump"     # a late plan that would make a vehicle jump: refused for the host


@dataclass(frozen=True)
class SwitchConfig:
    """How far a plan taken on after its start may move a vehicle off where it is going."""

    # the deviation of one step's switch, read as an acceleration: position error / dt^2 and speed
    # error / dt; below what the bridge's metrics count as abrupt (9 m/s^2)
    max_switch_accel_mps2: float = 6.0

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_switch_accel_mps2) and self.max_switch_accel_mps2 > 0):
            raise ValueError(f"max_switch_accel_mps2 must be a positive finite number, "
                             f"got {self.max_switch_accel_mps2}")


def switch_accel_mps2(last: VehicleCommand, new: Trajectory, target_time_s: float,
                      step_length_s: float) -> float:
    """The acceleration a switch to ``new`` at ``target_time_s`` asks of a vehicle whose last
    command was ``last`` (one step earlier): its position error against going on at the last
    command's speed and heading, over dt^2, or its speed error over dt, whichever is larger; inf
    when ``new`` does not cover the time."""
    target = target_at(new, target_time_s, last.heading_rad)
    if target is None:
        return math.inf
    dt = step_length_s
    x = last.x_m + last.speed_mps * dt * math.cos(last.heading_rad)
    y = last.y_m + last.speed_mps * dt * math.sin(last.heading_rad)
    return max(math.hypot(target.x_m - x, target.y_m - y) / (dt * dt),
               abs(target.speed_mps - last.speed_mps) / dt)


def late_switch_refusal(executors: Mapping[str, VehicleExecutor], trajectories, plan_start_s: float,
                        target_time_s: float, step_length_s: float, cfg: SwitchConfig) -> str | None:
    """Why a plan that starts at ``plan_start_s`` must not be taken on at ``target_time_s`` (None:
    take it). A plan on time (its start at most a step before) is always taken: its trajectories
    begin where the vehicles are. A late one is taken only when no vehicle that is on a trajectory
    would have to jump to its new one (``switch_accel_mps2`` within ``max_switch_accel_mps2``);
    otherwise the whole plan is refused for the host, whose vehicles stay on the plan they follow
    (verified as a whole, unlike a mix of two plans), and it counts as no fresh plan."""
    if target_time_s <= plan_start_s + step_length_s + _TIME_EPS_S:
        return None
    for traj in trajectories:
        ex = executors.get(traj.vehicle_id)
        last = ex.last_command if ex is not None else None
        if last is None or ex.trajectory is None:
            continue        # SUMO drives it: its first trajectory takes it from where it is
        if switch_accel_mps2(last, traj, target_time_s, step_length_s) > cfg.max_switch_accel_mps2:
            return REASON_LATE_JUMP
    return None
