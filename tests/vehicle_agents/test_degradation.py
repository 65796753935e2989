"""Safe degradation without a fresh verified plan (vehicle_agents.degradation + executor), on
hand-made trajectories: follow while covered, then the whole host brakes along its trajectories in
one slowed plan time, never into a junction a trajectory does not cross."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, Trajectory
from vehicle_agents.degradation import (
    MRM_REASONS,
    REASON_DEGRADED_FOLLOW,
    REASON_JUNCTION_TOO_CLOSE,
    REASON_MRM_BEFORE_JUNCTION,
    REASON_MRM_PATH_END,
    REASON_MRM_WITH_HOST,
    DegradationConfig,
    JunctionArea,
    TimeWarp,
    point_at_arc,
)
from vehicle_agents.executor import Bounds, HostManoeuvre, VehicleExecutor, degraded_commands, target_at

DT = 0.1
BOUNDS = Bounds(-500.0, -500.0, 500.0, 500.0)
CFG = DegradationConfig()
# a junction square from x = 100 to 120 (vehicles drive along +x at y = 0)
JUNCTION = JunctionArea([(100.0, -10.0), (120.0, -10.0), (120.0, 10.0), (100.0, 10.0)])
LENGTH_M = 5.0


def along_x(vid: str, xs, plan_id: int = 1, start_s: float = 0.0, y_m: float = 0.0) -> Trajectory:
    xs = np.asarray(xs, dtype=float)
    return Trajectory(vehicle_id=vid, plan_id=plan_id, start_time_s=start_s, time_step_s=DT,
                      points_xy_m=np.column_stack([xs, np.full(len(xs), y_m)]),
                      valid_until_s=start_s + DT * (len(xs) - 1))


def straight(vid: str, x0_m: float, speed_mps: float, n: int = 64, plan_id: int = 1,
             start_s: float = 0.0) -> Trajectory:
    """Constant speed along +x from x0, n points at 0.1 s."""
    return along_x(vid, x0_m + speed_mps * DT * np.arange(n), plan_id, start_s)


def drive(trajs: list[Trajectory], steps: int, junction: JunctionArea | None = JUNCTION):
    """A degraded host (no fresh plan) commanding its vehicles for ``steps`` steps: the commands
    per vehicle, the executors and the host's manoeuvre."""
    execs = {tr.vehicle_id: VehicleExecutor(tr.vehicle_id) for tr in trajs}
    for tr in trajs:
        assert execs[tr.vehicle_id].offer(tr)
    manoeuvre = HostManoeuvre()
    out: dict[str, list] = {vid: [] for vid in execs}
    for k in range(steps):
        for cmd in degraded_commands(execs, dict.fromkeys(execs, 0.0), k + 1, k * DT, DT, BOUNDS,
                                     junction, CFG, manoeuvre):
            out[cmd.vehicle_id].append(cmd)
    return out, execs, manoeuvre


def speeds_from_positions(cmds) -> np.ndarray:
    xs = np.array([c.x_m for c in cmds])
    return np.diff(xs) / DT


def executed_decel(cmds) -> float:
    """The largest deceleration of the executed motion, from the commanded positions (m/s^2)."""
    v = speeds_from_positions(cmds)
    return float((-np.diff(v) / DT).max(initial=0.0))


def test_a_trajectory_that_ends_is_followed_then_braked_to_a_stop_within_its_path() -> None:
    tr = straight("a", 0.0, 10.0, n=40)      # 39 m of path, ends at 3.9 s; no junction on the way
    cmds, _, man = drive([tr], 80)
    a = cmds["a"]
    assert all(c.mode == MODE_TRAJECTORY for c in a)          # never handed to SUMO: it stops in lane
    reasons = [c.reason for c in a]
    first_brake = reasons.index(REASON_MRM_PATH_END)
    assert first_brake > 10 and set(reasons[:first_brake]) == {REASON_DEGRADED_FOLLOW}
    for k, c in enumerate(a[:first_brake]):                   # while following: exactly the trajectory
        assert c.x_m == pytest.approx(10.0 * DT * (k + 1))
    xs = np.array([c.x_m for c in a])
    assert xs.max() <= 39.0 + 1e-6 and xs[-1] > 35.0
    v = speeds_from_positions(a)
    assert executed_decel(a) <= CFG.comfortable_decel_mps2 + 1e-6
    assert v[-10:] == pytest.approx(0.0, abs=1e-9) and a[-1].speed_mps == 0.0
    assert all(c.y_m == 0.0 and c.heading_rad == 0.0 for c in a)   # in its lane, facing along it
    assert isinstance(man.warp, TimeWarp) and man.warp.stop_plan_time_s <= 3.9 + 1e-9


def test_never_enters_a_junction_its_trajectory_does_not_cross() -> None:
    # reaches the junction at x = 100 after 5 s and ends inside it at x = 113
    tr = straight("a", 50.0, 10.0, n=64)
    cmds, _, _ = drive([tr], 120)
    a = cmds["a"]
    xs = np.array([c.x_m for c in a])
    assert xs.max() <= 100.0 - CFG.stop_margin_m + 1e-6      # stopped before the junction
    assert not JUNCTION.contains(np.column_stack([xs, np.zeros_like(xs)])).any()
    assert REASON_MRM_BEFORE_JUNCTION in {c.reason for c in a}
    assert executed_decel(a) <= CFG.comfortable_decel_mps2 + 1e-6
    assert a[-1].speed_mps == 0.0 and xs[-1] == pytest.approx(xs[-5])


def test_a_trajectory_that_covers_the_whole_crossing_is_followed_through_it() -> None:
    tr = straight("a", 80.0, 10.0, n=64)     # x 80 -> 143: in and out of the junction
    cmds, _, _ = drive([tr], 30)
    a = cmds["a"]
    assert {c.reason for c in a} == {REASON_DEGRADED_FOLLOW}
    assert a[-1].x_m == pytest.approx(80.0 + 10.0 * DT * 30)


def test_too_close_to_stop_before_the_junction_goes_on_with_its_host() -> None:
    # 4 m before the junction at 13.89 m/s: stopping needs 24 m/s^2, far beyond max_decel
    tr = straight("a", 96.0, 13.89, n=12)    # and the trajectory ends inside the junction
    cmds, _, man = drive([tr], 30)
    assert {c.reason for c in cmds["a"]} == {REASON_JUNCTION_TOO_CLOSE} and man.too_close == {"a"}
    assert cmds["a"][-1].x_m > 100.0 and cmds["a"][-1].speed_mps == 0.0   # stopped on its trajectory


def test_the_whole_host_brakes_together_in_one_plan_time() -> None:
    """Every command of a braking host is its vehicle's trajectory point at one plan time tau, the
    same for all of them, never ahead of the clock: the configuration the plan verified."""
    leader = straight("lead", 30.0, 10.0, n=30)       # ends early: sets the manoeuvre
    follower = straight("follow", 10.0, 10.0, n=64)
    inside = straight("inside", 105.0, 10.0, n=64)    # in the junction
    leaving = straight("out", 125.0, 10.0, n=64)      # past it
    trajs = {tr.vehicle_id: tr for tr in (leader, follower, inside, leaving)}
    cmds, _, man = drive(list(trajs.values()), 60)
    assert man.warp is not None and man.warp.vehicle_id == "lead"
    k_brake = [c.reason for c in cmds["lead"]].index(REASON_MRM_PATH_END)
    for vid in ("follow", "inside", "out"):
        assert [c.reason for c in cmds[vid]].index(REASON_MRM_WITH_HOST) == k_brake   # the same step
    for k in range(60):
        t = (k + 1) * DT
        tau, _ = man.warp.plan_time(t)
        tau = tau if k >= k_brake else t
        assert tau <= t + 1e-9
        for vid, tr in trajs.items():
            p = target_at(tr, min(tau, tr.valid_until_s))
            assert (cmds[vid][k].x_m, cmds[vid][k].y_m) == pytest.approx((p.x_m, p.y_m))
    for vid in trajs:
        assert executed_decel(cmds[vid]) <= CFG.comfortable_decel_mps2 + 1e-6
        assert cmds[vid][-1].speed_mps == 0.0


def test_the_cause_of_lost_gaps_a_braking_leader_and_a_follower_stopping_at_its_path_end() -> None:
    """The case measured under 30 % plan loss (two vehicles on one approach): the leader slow and
    about to speed up again on its trajectory, the follower faster, on a trajectory that ends
    sooner. The follower's path end makes the host brake. Braked each on its own (the follower to
    its path end, the leader from its speed at a fixed 3 m/s^2, as the manoeuvre did before it
    kept one plan time), the leader stops where its trajectory never is while the follower stops
    at its path end, which was verified only against where the leader's trajectory is by then:
    their footprints came within 0.71 m (6.9 m in the plan). Braked in one plan time, the two keep
    the spacing of their plan."""
    t = DT * np.arange(64)
    leader = along_x("lead", 25.0 + 2.0 * t + t * t)        # 2 m/s, speeding up at 2 m/s^2
    follower = straight("follow", 0.0, 10.0, n=24)          # 10 m/s, its trajectory ends at x = 23
    planned = min(float(leader.points_xy_m[k, 0] - follower.points_xy_m[k, 0]) for k in range(24))
    assert planned - LENGTH_M == pytest.approx(6.89, abs=0.01)
    cmds, _, man = drive([leader, follower], 60)
    assert man.warp is not None and man.warp.vehicle_id == "follow"
    assert {c.reason for c in cmds["lead"][-10:]} == {REASON_MRM_WITH_HOST}
    gaps = [lc.x_m - fc.x_m - LENGTH_M for lc, fc in zip(cmds["lead"], cmds["follow"], strict=True)]
    assert min(gaps) >= planned - LENGTH_M - 1e-6
    assert cmds["lead"][-1].speed_mps == 0.0 and cmds["follow"][-1].speed_mps == 0.0


def test_a_fresh_plan_ends_the_manoeuvre() -> None:
    tr = straight("a", 0.0, 10.0, n=30)
    cmds, execs, man = drive([tr], 40)
    ex = execs["a"]
    assert man.warp is not None
    xs_stop = cmds["a"][-1].x_m
    fresh = straight("a", xs_stop, 0.0, n=64, plan_id=2, start_s=4.0)
    assert ex.offer(fresh)
    man.reset()
    cmd = ex.command(41, 4.1, BOUNDS)
    assert man.warp is None and cmd.reason == "" and cmd.x_m == pytest.approx(xs_stop)


def test_without_any_trajectory_a_degraded_vehicle_is_sumos() -> None:
    execs = {"a": VehicleExecutor("a")}
    (cmd,) = degraded_commands(execs, {"a": 0.0}, 1, 0.0, DT, BOUNDS, JUNCTION, CFG, HostManoeuvre())
    assert cmd.mode == MODE_SUMO and cmd.reason == "no_trajectory"


def test_junction_area_path_geometry_and_settings() -> None:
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
    with pytest.raises(ValueError, match="positive rate"):
        TimeWarp(0.0, 0.0)
    warp = TimeWarp(1.0, 0.5)
    assert warp.plan_time(0.5) == (1.0, 1.0) and warp.stop_plan_time_s == 2.0
    assert warp.plan_time(2.0) == pytest.approx((1.75, 0.5)) and warp.plan_time(9.0) == (2.0, 0.0)


def test_a_host_of_standing_vehicles_holds_them_where_they_stand() -> None:
    queued = straight("queued", 60.0, 0.0, n=64)     # stands still for its whole horizon
    moving = straight("moving", 0.0, 10.0, n=64)
    cmds, _, _ = drive([queued, moving], 10)
    assert all(c.x_m == pytest.approx(60.0) and c.speed_mps == 0.0 for c in cmds["queued"])
    assert {c.reason for c in cmds["moving"]} == {REASON_DEGRADED_FOLLOW}


def test_no_manoeuvre_ever_stops_abruptly() -> None:
    """A trajectory that itself ends sooner than a comfortable stop, and a fast vehicle next to it:
    both stop within their paths, neither in one step."""
    # ends 12 m ahead at 10 m/s: shorter than a comfortable stop (16.7 m), 4.2 m/s^2 stops in it
    short = straight("short", 0.0, 10.0, n=13)
    fast = straight("fast", -40.0, 13.89, n=64)
    cmds, _, _ = drive([short, fast], 60, junction=None)
    assert max(c.x_m for c in cmds["short"]) <= 12.0 + 1e-6 and cmds["short"][-1].speed_mps == 0.0
    for vid in ("short", "fast"):
        assert executed_decel(cmds[vid]) <= CFG.max_decel_mps2 + 1e-6
        assert {c.reason for c in cmds[vid]} <= {REASON_DEGRADED_FOLLOW, *MRM_REASONS}
