"""The pure executor: interpolation, clipping, heading, speed and every fallback reason."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, Trajectory
from vehicle_agents import executor as ex

BOUNDS = ex.Bounds(-100.0, -100.0, 100.0, 100.0)


def straight(
    vehicle_id: str = "v0", start_s: float = 10.0, n: int = 11, vx: float = 10.0, **kw
) -> Trajectory:
    t = np.arange(n) * 0.1
    pts = np.stack([vx * t, np.zeros(n)], axis=1)
    return Trajectory(
        vehicle_id=vehicle_id, plan_id=kw.pop("plan_id", 3), start_time_s=start_s, time_step_s=0.1,
        points_xy_m=pts, valid_until_s=kw.pop("valid_until_s", start_s + 1.0), **kw,
    )


def test_target_at_a_grid_point_and_between_points() -> None:
    traj = straight()
    cmd = ex.command_for_step("v0", 100, 10.1, traj, BOUNDS)
    assert cmd.mode == MODE_TRAJECTORY and cmd.step == 100 and cmd.plan_id == 3
    assert cmd.x_m == pytest.approx(1.0) and cmd.y_m == pytest.approx(0.0)
    assert cmd.speed_mps == pytest.approx(10.0)
    assert cmd.heading_rad == pytest.approx(0.0)
    mid = ex.target_at(traj, 10.15)
    assert mid is not None and mid.x_m == pytest.approx(1.5)


def test_heading_from_adjacent_points_northward() -> None:
    pts = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]])
    traj = Trajectory("v", 1, 0.0, 0.1, pts, 1.0)
    cmd = ex.command_for_step("v", 0, 0.1, traj, BOUNDS)
    assert cmd.heading_rad == pytest.approx(math.pi / 2)
    # the last point takes the last segment's heading
    end = ex.target_at(traj, 0.2)
    assert end is not None and end.heading_rad == pytest.approx(math.pi / 2)


def test_stationary_segment_keeps_previous_heading_and_never_moving_uses_current() -> None:
    pts = np.array([[0.0, 0.0], [-1.0, 0.0], [-1.0, 0.0], [-1.0, 0.0]])
    traj = Trajectory("v", 1, 0.0, 0.1, pts, 1.0)
    tgt = ex.target_at(traj, 0.25)
    assert tgt is not None and abs(tgt.heading_rad) == pytest.approx(math.pi) and tgt.speed_mps == 0.0
    still = Trajectory("v", 1, 0.0, 0.1, np.zeros((3, 2)), 1.0)
    tgt = ex.target_at(still, 0.1, fallback_heading_rad=1.25)
    assert tgt is not None and tgt.heading_rad == pytest.approx(1.25)


def test_carried_headings_and_speeds_are_used() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    traj = Trajectory("v", 1, 0.0, 0.1, pts, 1.0, headings_rad=np.array([0.0, 0.2, 0.4]),
                      speeds_mps=np.array([1.0, 2.0, 3.0]))
    tgt = ex.target_at(traj, 0.15)
    assert tgt is not None
    assert tgt.heading_rad == pytest.approx(0.3) and tgt.speed_mps == pytest.approx(2.5)


def test_heading_interpolation_across_pi() -> None:
    pts = np.array([[0.0, 0.0], [-1.0, 0.0]])
    traj = Trajectory("v", 1, 0.0, 0.1, pts, 1.0, headings_rad=np.array([3.0, -3.0]))
    tgt = ex.target_at(traj, 0.05)
    assert tgt is not None and abs(tgt.heading_rad) == pytest.approx(math.pi, abs=1e-9)


def test_target_is_clipped_to_map_bounds() -> None:
    traj = straight(vx=2000.0)
    cmd = ex.command_for_step("v0", 1, 10.1, traj, BOUNDS)
    assert cmd.mode == MODE_TRAJECTORY and cmd.x_m == 100.0
    assert BOUNDS.clip(150.0, -150.0) == (100.0, -100.0, True)
    assert BOUNDS.clip(1.0, 2.0) == (1.0, 2.0, False)


@pytest.mark.parametrize(
    ("trajectory", "time_s", "reason"),
    [
        (None, 10.1, ex.REASON_NO_TRAJECTORY),
        (straight(valid_until_s=10.05), 10.1, ex.REASON_STALE),
        (straight(), 9.5, ex.REASON_NOT_COVERED),
        (straight(valid_until_s=50.0), 12.0, ex.REASON_NOT_COVERED),
        (straight(vehicle_id="other"), 10.1, ex.REASON_MALFORMED),
    ],
)
def test_fallbacks_are_mode_sumo_with_a_reason(trajectory, time_s, reason) -> None:
    cmd = ex.command_for_step("v0", 7, time_s, trajectory, BOUNDS)
    assert cmd.mode == MODE_SUMO and cmd.step == 7
    assert ex.reason_key(cmd.reason) == reason


def test_malformed_points_and_time_steps() -> None:
    pts = np.array([[0.0, 0.0], [np.nan, 1.0]])
    bad = Trajectory("v", 1, 0.0, 0.1, pts, 1.0)
    assert "NaN" in (ex.trajectory_problem(bad) or "")
    assert ex.command_for_step("v", 0, 0.1, bad, BOUNDS).mode == MODE_SUMO
    zero_dt = Trajectory("v", 1, 0.0, 0.0, np.zeros((3, 2)), 1.0)
    assert ex.trajectory_problem(zero_dt) is not None
    single = Trajectory("v", 1, 0.0, 0.1, np.zeros((1, 2)), 1.0)
    assert ex.trajectory_problem(single) is not None
    neg = Trajectory("v", 1, 0.0, 0.1, np.zeros((2, 2)), 1.0, speeds_mps=np.array([1.0, -1.0]))
    assert ex.trajectory_problem(neg) == "negative speeds"


def test_no_map_falls_back() -> None:
    cmd = ex.command_for_step("v0", 1, 10.1, straight(), None)
    assert cmd.mode == MODE_SUMO and cmd.reason == ex.REASON_NO_MAP


def test_bounds_validation() -> None:
    with pytest.raises(ValueError, match="empty"):
        ex.Bounds(1.0, 0.0, 0.0, 1.0)
    with pytest.raises(ValueError, match="finite"):
        ex.Bounds(0.0, 0.0, math.inf, 1.0)


def test_vehicle_executor_keeps_newest_plan_and_counts_fallbacks() -> None:
    v = ex.VehicleExecutor("v0")
    assert v.command(0, 10.1, BOUNDS).mode == MODE_SUMO
    assert v.offer(straight(plan_id=5))
    assert not v.offer(straight(plan_id=4)), "an older plan must not replace a newer one"
    assert not v.offer(straight(vehicle_id="v1", plan_id=9))
    assert v.pending is not None and v.pending.plan_id == 5
    assert v.command(1, 10.1, BOUNDS).mode == MODE_TRAJECTORY
    assert v.trajectory.plan_id == 5 and v.pending is None and v.late_switches == 0
    assert (v.commands_sent, v.fallbacks) == (2, 1)


def test_a_newer_plan_that_leaves_the_vehicle_out_withdraws_its_older_trajectory() -> None:
    """Plans are verified as a whole: an older plan's trajectory is never executed beside a newer plan."""
    v = ex.VehicleExecutor("v0")
    assert v.offer(straight(plan_id=5))
    assert not v.withdraw(5), "the plan that carries the trajectory does not withdraw it"
    assert v.command(1, 10.1, BOUNDS).mode == MODE_TRAJECTORY
    assert v.withdraw(6)
    cmd = v.command(2, 10.2, BOUNDS)
    assert cmd.mode == MODE_SUMO and cmd.reason == ex.REASON_NOT_IN_PLAN and cmd.plan_id == 6
    assert ex.reason_key(cmd.reason) in ex.FALLBACK_REASONS
    assert not v.offer(straight(plan_id=5)), "a plan older than the one that left it out"
    assert v.offer(straight(plan_id=7)), "a later plan that includes the vehicle takes over again"
    assert v.command(3, 10.3, BOUNDS).mode == MODE_TRAJECTORY


def test_a_plan_that_starts_later_takes_over_at_its_start_without_a_jump() -> None:
    """A planner that plans ahead (lead_steps) starts the new trajectory where the current one puts
    the vehicle at the new start: the current one is followed up to then, the switch is seamless."""
    v = ex.VehicleExecutor("v0")
    v.offer(straight(plan_id=5, start_s=10.0, vx=10.0))
    assert v.command(1, 10.1, BOUNDS).x_m == pytest.approx(1.0)
    # plan 6 is computed from the states at 10.1 and starts at 10.5, at plan 5's point there (5 m),
    # then drives at 4 m/s; it arrives early (before 10.2)
    later = Trajectory("v0", 6, 10.5, 0.1, np.stack([5.0 + 0.4 * np.arange(11), np.zeros(11)], axis=1), 11.5)
    assert v.offer(later)
    xs = [v.command(k, 10.1 + 0.1 * k, BOUNDS).x_m for k in range(1, 7)]   # targets 10.2 ... 10.7
    assert xs == pytest.approx([2.0, 3.0, 4.0, 5.0, 5.4, 5.8])             # 10 m/s, then 4 m/s from 5 m
    assert v.trajectory.plan_id == 6 and v.late_switches == 0


def test_a_plan_that_arrives_after_its_start_is_taken_at_once_and_counted_late() -> None:
    v = ex.VehicleExecutor("v0")
    v.offer(straight(plan_id=5, start_s=10.0))
    v.command(1, 10.1, BOUNDS)
    v.offer(straight(plan_id=6, start_s=10.2))
    assert v.command(2, 10.2, BOUNDS).plan_id == 6 and v.late_switches == 0     # exactly at its start
    v.offer(straight(plan_id=7, start_s=10.3))
    assert v.command(3, 10.4, BOUNDS).plan_id == 7 and v.late_switches == 0     # lockstep: start + 1 step
    v.offer(straight(plan_id=8, start_s=10.4))
    assert v.command(4, 10.6, BOUNDS).plan_id == 8 and v.late_switches == 1     # two steps after its start


def test_a_later_plan_without_the_vehicle_withdraws_its_trajectory_at_that_plans_start() -> None:
    v = ex.VehicleExecutor("v0")
    v.offer(straight(plan_id=5, start_s=10.0))
    assert v.command(1, 10.1, BOUNDS).mode == MODE_TRAJECTORY
    assert v.withdraw(6, at_time_s=10.4)
    assert not v.withdraw(6, at_time_s=10.4), "withdrawn once"
    modes = [v.command(k, 10.0 + 0.1 * k, BOUNDS).mode for k in (2, 3, 4)]
    assert modes == [MODE_TRAJECTORY, MODE_TRAJECTORY, MODE_SUMO]
    cmd = v.command(5, 10.5, BOUNDS)
    assert cmd.reason == ex.REASON_NOT_IN_PLAN and cmd.plan_id == 6
    # a pending trajectory of an older plan never takes effect once a newer plan left the vehicle out
    w = ex.VehicleExecutor("v0")
    w.offer(straight(plan_id=5, start_s=10.0))
    w.command(1, 10.1, BOUNDS)
    w.offer(straight(plan_id=6, start_s=10.5))
    assert w.withdraw(7, at_time_s=10.9) and w.pending is None
    assert w.command(2, 10.6, BOUNDS).plan_id == 5     # still plan 5 up to plan 7's start
    assert not w.offer(straight(plan_id=6, start_s=10.5)), "older than the withdrawal"


def _following(traj: Trajectory, until_s: float) -> ex.VehicleExecutor:
    """An executor that has followed ``traj`` up to the command for ``until_s``."""
    e = ex.VehicleExecutor(traj.vehicle_id)
    assert e.offer(traj)
    t = traj.start_time_s + 0.1
    while t <= until_s + 1e-9:
        e.command(0, t, BOUNDS)
        t += 0.1
    return e


def test_a_late_plan_that_would_make_a_vehicle_jump_is_refused_for_the_host() -> None:
    old = straight(start_s=10.0, n=64, vx=10.0, plan_id=3)
    execs = {"v0": _following(old, 10.3)}           # at 10.3 s on its trajectory, 3 m along
    cfg = ex.SwitchConfig()
    # the next plan starts at 10.2 s from where the vehicle was then, but slower: taken on at 10.4 s
    # it would put the vehicle 1 m behind where it is going (and 5 m/s slower)
    slower = Trajectory("v0", 4, 10.2, 0.1, np.stack([2.0 + 5.0 * np.arange(64) * 0.1, np.zeros(64)], 1),
                        16.5)
    assert ex.switch_accel_mps2(execs["v0"].last_command, slower, 10.4, 0.1) > cfg.max_switch_accel_mps2
    assert ex.late_switch_refusal(execs, [slower], 10.2, 10.4, 0.1, cfg) == ex.REASON_LATE_JUMP
    # on time (taken on one step after its start) it is always taken: it starts where the vehicle is
    assert ex.late_switch_refusal(execs, [slower], 10.3, 10.4, 0.1, cfg) is None
    # late but the same motion (a kept trajectory): taken
    same = Trajectory("v0", 4, 10.2, 0.1, np.stack([2.0 + 10.0 * np.arange(64) * 0.1, np.zeros(64)], 1),
                      16.5)
    assert ex.late_switch_refusal(execs, [same], 10.2, 10.4, 0.1, cfg) is None
    # a vehicle SUMO drives (no trajectory yet) takes its first trajectory from where it is
    assert ex.late_switch_refusal({"v0": ex.VehicleExecutor("v0")}, [slower], 10.2, 10.4, 0.1, cfg) is None
    with pytest.raises(ValueError, match="max_switch_accel"):
        ex.SwitchConfig(max_switch_accel_mps2=0.0)
