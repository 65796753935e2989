"""Safe degradation without a fresh verified plan (vehicle_agents.degradation + executor), on
hand-made trajectories that end: follow while covered, then brake in the path, never into a junction
the trajectory does not cross, and the whole host brakes together."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, Trajectory
from vehicle_agents.degradation import (
    REASON_DEGRADED_FOLLOW,
    REASON_JUNCTION_TOO_CLOSE,
    REASON_MRM_BEFORE_JUNCTION,
    REASON_MRM_PATH_END,
    REASON_MRM_WITH_HOST,
    Brake,
    DegradationConfig,
    JunctionArea,
    point_at_arc,
)
from vehicle_agents.executor import Bounds, VehicleExecutor, degraded_commands

DT = 0.1
BOUNDS = Bounds(-500.0, -500.0, 500.0, 500.0)
CFG = DegradationConfig()
# a junction square from x = 100 to 120 (vehicles drive along +x at y = 0)
JUNCTION = JunctionArea([(100.0, -10.0), (120.0, -10.0), (120.0, 10.0), (100.0, 10.0)])


def straight(vid: str, x0_m: float, speed_mps: float, n: int = 64, plan_id: int = 1,
             start_s: float = 0.0) -> Trajectory:
    """Constant speed along +x from x0, n points at 0.1 s."""
    xs = x0_m + speed_mps * DT * np.arange(n)
    return Trajectory(vehicle_id=vid, plan_id=plan_id, start_time_s=start_s, time_step_s=DT,
                      points_xy_m=np.column_stack([xs, np.zeros(n)]), valid_until_s=start_s + DT * (n - 1))


def drive(trajs: list[Trajectory], steps: int, junction: JunctionArea | None = JUNCTION):
    """A degraded host (no fresh plan) commanding its vehicles for ``steps`` steps: the commands
    per vehicle, and the executors."""
    execs = {tr.vehicle_id: VehicleExecutor(tr.vehicle_id) for tr in trajs}
    for tr in trajs:
        assert execs[tr.vehicle_id].offer(tr)
    out: dict[str, list] = {vid: [] for vid in execs}
    for k in range(steps):
        for cmd in degraded_commands(execs, dict.fromkeys(execs, 0.0), k + 1, k * DT, DT, BOUNDS,
                                     junction, CFG):
            out[cmd.vehicle_id].append(cmd)
    return out, execs


def speeds_from_positions(cmds) -> np.ndarray:
    xs = np.array([c.x_m for c in cmds])
    return np.diff(xs) / DT


def test_a_trajectory_that_ends_is_followed_then_braked_to_a_stop_within_its_path() -> None:
    tr = straight("a", 0.0, 10.0, n=40)      # 39 m of path, ends at 3.9 s; no junction on the way
    cmds, _ = drive([tr], 80)
    a = cmds["a"]
    assert all(c.mode == MODE_TRAJECTORY for c in a)          # never handed to SUMO: it stops in lane
    reasons = [c.reason for c in a]
    first_brake = reasons.index(REASON_MRM_PATH_END)
    assert first_brake > 10 and set(reasons[:first_brake]) == {REASON_DEGRADED_FOLLOW}
    # while following: exactly the trajectory
    for k, c in enumerate(a[:first_brake]):
        assert c.x_m == pytest.approx(10.0 * DT * (k + 1))
    # braking: within the path, at the comfortable deceleration, to a standstill that is held
    xs = np.array([c.x_m for c in a])
    assert xs.max() <= 39.0 + 1e-6 and xs[-1] > 35.0
    v = speeds_from_positions(a)
    decel = -np.diff(v) / DT
    assert decel.max() <= CFG.comfortable_decel_mps2 + 1e-6
    assert v[-10:] == pytest.approx(0.0, abs=1e-9) and a[-1].speed_mps == 0.0
    assert all(c.y_m == 0.0 and c.heading_rad == 0.0 for c in a)   # in its lane, facing along it


def test_never_enters_a_junction_its_trajectory_does_not_cross() -> None:
    # reaches the junction at x = 100 after 5 s and ends inside it at x = 113
    tr = straight("a", 50.0, 10.0, n=64)
    cmds, _ = drive([tr], 120)
    a = cmds["a"]
    xs = np.array([c.x_m for c in a])
    assert xs.max() < 100.0                                     # stopped before the junction
    assert not JUNCTION.contains(np.column_stack([xs, np.zeros_like(xs)])).any()
    assert REASON_MRM_BEFORE_JUNCTION in {c.reason for c in a}
    decel = -np.diff(speeds_from_positions(a)) / DT
    assert decel.max() <= CFG.max_decel_mps2 + 1e-6
    assert a[-1].speed_mps == 0.0 and xs[-1] == pytest.approx(xs[-5])


def test_a_trajectory_that_covers_the_whole_crossing_is_followed_through_it() -> None:
    tr = straight("a", 80.0, 10.0, n=64)     # x 80 -> 143: in and out of the junction
    cmds, _ = drive([tr], 40)
    a = cmds["a"]
    assert {c.reason for c in a} == {REASON_DEGRADED_FOLLOW}
    assert a[-1].x_m == pytest.approx(80.0 + 10.0 * DT * 40)


def test_too_close_to_stop_before_the_junction_keeps_the_verified_trajectory() -> None:
    # 4 m before the junction at 13.89 m/s: stopping needs 24 m/s^2, far beyond max_decel
    tr = straight("a", 96.0, 13.89, n=12)    # and the trajectory ends inside the junction
    cmds, _ = drive([tr], 3)
    assert cmds["a"][0].reason == REASON_JUNCTION_TOO_CLOSE
    assert cmds["a"][0].x_m == pytest.approx(96.0 + 1.389)


def test_when_one_vehicle_brakes_every_vehicle_still_approaching_brakes_with_it() -> None:
    leader = straight("lead", 30.0, 10.0, n=30)      # ends early: needs its manoeuvre first
    follower = straight("follow", 10.0, 10.0, n=64)  # would run into the braking leader
    inside = straight("inside", 105.0, 10.0, n=64)   # in the junction: keeps clearing it
    cmds, _ = drive([leader, follower, inside], 60)
    reasons_f = [c.reason for c in cmds["follow"]]
    k_lead = [c.reason for c in cmds["lead"]].index(REASON_MRM_PATH_END)
    assert reasons_f.index(REASON_MRM_WITH_HOST) == k_lead          # the same step
    assert {c.reason for c in cmds["inside"][:40]} == {REASON_DEGRADED_FOLLOW}
    gaps = [lc.x_m - fc.x_m for lc, fc in zip(cmds["lead"], cmds["follow"], strict=True)]
    assert min(gaps) >= 20.0 - 1e-6                                 # the gap never closes
    decel = -np.diff(speeds_from_positions(cmds["follow"])) / DT
    assert decel.max() <= CFG.comfortable_decel_mps2 + 1e-6


def test_a_vehicle_leaving_the_junction_is_not_held_up_by_the_host_braking() -> None:
    leaving = straight("out", 125.0, 10.0, n=64)    # past the junction, heading away from it
    short = straight("lead", 30.0, 10.0, n=30)      # makes the host brake
    cmds, _ = drive([leaving, short], 20)
    assert REASON_MRM_PATH_END in {c.reason for c in cmds["lead"]}
    assert {c.reason for c in cmds["out"]} == {REASON_DEGRADED_FOLLOW}
    assert cmds["out"][-1].x_m == pytest.approx(125.0 + 10.0 * DT * 20)


def test_a_fresh_plan_ends_the_manoeuvre() -> None:
    tr = straight("a", 0.0, 10.0, n=30)
    cmds, execs = drive([tr], 40)
    ex = execs["a"]
    assert isinstance(ex.brake, Brake)
    xs_stop = cmds["a"][-1].x_m
    fresh = straight("a", xs_stop, 0.0, n=64, plan_id=2, start_s=4.0)
    assert ex.offer(fresh)
    cmd = ex.command(41, 4.1, BOUNDS)
    assert ex.brake is None and cmd.reason == "" and cmd.x_m == pytest.approx(xs_stop)


def test_without_any_trajectory_a_degraded_vehicle_is_sumos() -> None:
    execs = {"a": VehicleExecutor("a")}
    (cmd,) = degraded_commands(execs, {"a": 0.0}, 1, 0.0, DT, BOUNDS, JUNCTION, CFG)
    assert cmd.mode == MODE_SUMO and cmd.reason == "no_trajectory"


def test_junction_area_and_path_geometry() -> None:
    inside = JUNCTION.contains(np.array([[110.0, 0.0], [99.0, 0.0], [121.0, 5.0]]))
    assert inside.tolist() == [True, False, False]
    assert JUNCTION.approaching(90.0, 0.0, 0.0) and not JUNCTION.approaching(130.0, 0.0, 0.0)
    assert not JUNCTION.approaching(110.0, 0.0, 0.0)
    bent = Trajectory(vehicle_id="b", plan_id=1, start_time_s=0.0, time_step_s=DT,
                      points_xy_m=np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), valid_until_s=0.2)
    assert point_at_arc(bent, 1.5, 0.0) == pytest.approx((1.0, 0.5, math.pi / 2))
    assert point_at_arc(bent, 9.0, 0.0)[:2] == pytest.approx((1.0, 1.0))
    with pytest.raises(ValueError, match="at least 3"):
        JunctionArea([(0.0, 0.0), (1.0, 1.0)])
    with pytest.raises(ValueError, match="max_decel_mps2"):
        DegradationConfig(comfortable_decel_mps2=4.0, max_decel_mps2=3.0)


def test_a_vehicle_already_standing_in_a_queue_does_not_make_the_host_brake() -> None:
    queued = straight("queued", 60.0, 0.0, n=64)     # stands still for its whole horizon
    moving = straight("moving", 0.0, 10.0, n=64)
    cmds, _ = drive([queued, moving], 10)
    assert {c.reason for c in cmds["queued"]} == {REASON_MRM_PATH_END}
    assert all(c.x_m == pytest.approx(60.0) and c.speed_mps == 0.0 for c in cmds["queued"])
    assert {c.reason for c in cmds["moving"]} == {REASON_DEGRADED_FOLLOW}


def executed_decel(cmds) -> float:
    """The largest deceleration of the executed motion, from the commanded positions (m/s^2)."""
    v = speeds_from_positions(cmds)
    return float((-np.diff(v) / DT).max(initial=0.0))


def test_no_manoeuvre_ever_stops_abruptly() -> None:
    """A trajectory that itself ends sooner than a comfortable stop, and a vehicle braking with its
    host close to a junction it cannot cross: neither is stopped in one step."""
    # ends 12 m ahead at 10 m/s: shorter than a comfortable stop (16.7 m), 4.2 m/s^2 stops in it
    short = straight("short", 0.0, 10.0, n=13)
    cmds, _ = drive([short], 30, junction=None)
    assert max(c.x_m for c in cmds["short"]) <= 12.0 + 1e-6 and cmds["short"][-1].speed_mps == 0.0
    assert executed_decel(cmds["short"]) < 5.0          # far below what the bridge counts as abrupt
    # another vehicle makes the host brake while this one is 12 m before a junction its trajectory
    # does not cross at 13.89 m/s: stopping there needs 8 m/s^2, more than max_decel: it keeps going
    close = straight("close", 88.0 - 13.89 * 0.1, 13.89, n=20)
    lead = straight("lead", 0.0, 5.0, n=8)
    cmds, execs = drive([close, lead], 3)
    assert REASON_MRM_PATH_END in {c.reason for c in cmds["lead"]}
    assert execs["close"].brake is None and cmds["close"][0].x_m == pytest.approx(88.0)
    assert executed_decel(cmds["close"]) == pytest.approx(0.0, abs=1e-6)
