"""Planning ahead (``lead_steps``): every vehicle from where it will be when the plan takes effect."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dsip_ros import types as t
from planner_node.config import PlannerConfig
from planner_node.intake.lead import predict_at_start
from planner_node.query import Planner
from tests.planner_node.planner_doubles import ProfileDouble, crossing_map, snapshot, south, west


def _traj(vid: str, start_s: float, x0: float, v: float, plan_id: int = 1, n: int = 64) -> t.Trajectory:
    tt = np.arange(n) * 0.1
    return t.Trajectory(vid, plan_id, start_s, 0.1, np.stack([x0 + v * tt, np.full(n, -1.6)], axis=1),
                        start_s + 6.3, headings_rad=np.zeros(n), speeds_mps=np.full(n, v))


def test_a_vehicle_on_its_trajectory_is_placed_where_the_trajectory_has_it_at_the_start():
    snap = snapshot(west("a", -30.0 + 0.8, speed=8.0), step=12)        # at 1.2 s, 0.1 s after start
    lead = predict_at_start(snap, [(1.1, {"a": _traj("a", 1.1, -30.0, 8.0)})], 4, 0.1)
    (st,) = lead.snapshot.vehicles
    assert lead.on_plan == ("a",) and lead.straight == ()
    assert lead.snapshot.time_s == pytest.approx(1.6) and lead.snapshot.step == 12
    assert (st.x_m, st.y_m, st.speed_mps) == pytest.approx((-30.0 + 8.0 * 0.5, -1.6, 8.0))


def test_a_vehicle_off_or_past_its_trajectory_or_without_one_goes_straight_on_with_sumos_acceleration():
    braking = dataclasses.replace(west("b", -20.0, speed=10.0), accel_mps2=-4.0)
    snap = snapshot(west("a", -25.0, speed=8.0), braking, south("c", -30.0, speed=5.0), step=12)
    published = [(0.0, {"c": _traj("c", 0.0, -30.0, 5.0, n=14)}),    # ends before the start (1.6 s)
                 (1.1, {"a": _traj("a", 1.1, -30.0, 8.0),              # 4.2 m off its trajectory's point
                        "c": _traj("c", 1.1, -30.0, 5.0)})]            # c not on this one (2 m behind)
    lead = predict_at_start(snap, published, 4, 0.1)
    a, b, c = lead.snapshot.vehicles
    assert lead.on_plan == () and lead.straight == ("a", "b", "c")
    assert (a.x_m, a.speed_mps) == pytest.approx((-25.0 + 8.0 * 0.4, 8.0))
    # SUMO's Euler steps at -4 m/s^2: 9.6, 9.2, 8.8, 8.4 m/s over four 0.1 s steps
    assert (b.x_m, b.speed_mps) == pytest.approx((-20.0 + 0.1 * (9.6 + 9.2 + 8.8 + 8.4), 8.4))
    assert (c.x_m, c.y_m) == pytest.approx((1.6, -30.0 + 2.0))       # straight on at 5 m/s
    assert predict_at_start(snap, published, 0, 0.1).snapshot is snap
    with pytest.raises(ValueError, match="lead_steps"):
        predict_at_start(snap, published, -1, 0.1)


def test_a_vehicle_sumo_drives_freely_is_predicted_at_krauss_expected_speed_not_its_last_dawdle():
    # a new vehicle at the limit whose last step was a dawdle (-1.13 m/s^2), predicted with that
    # acceleration, is 0.12 m short, and its first planned step is a jump
    dawdled = dataclasses.replace(west("a", -193.52, speed=13.78), accel_mps2=-1.13)
    below = dataclasses.replace(west("b", -100.0, speed=10.02), accel_mps2=-0.68)
    braking = dataclasses.replace(west("c", -60.0, speed=10.0), accel_mps2=-4.0)
    elsewhere = dataclasses.replace(west("d", -20.0, speed=10.0), accel_mps2=-1.0, lane_id="unknown")
    snap = snapshot(dawdled, below, braking, elsewhere, step=44)
    limits = {dawdled.lane_id: 13.89}
    new = frozenset("abcd")                      # SUMO has driven them since they entered
    a, b, c, d = predict_at_start(snap, [], 4, 0.1, lane_limits_mps=limits,
                                  never_planned=new).snapshot.vehicles
    # free at the limit: 13.89 - 0.065 every step (SUMO then drove it 1.38 m a step)
    assert a.speed_mps == pytest.approx(13.825) and a.x_m == pytest.approx(-193.52 + 4 * 1.3825)
    # free below it: +0.26 less 0.065 a step
    assert b.speed_mps == pytest.approx(10.02 + 4 * 0.195)
    assert b.x_m == pytest.approx(-100.0 + 0.1 * sum(10.02 + 0.195 * j for j in (1, 2, 3, 4)))
    # braking harder than any dawdle: its own deceleration, as without limits
    assert c.speed_mps == pytest.approx(8.4)
    # a lane without a known limit: its last acceleration
    assert d.speed_mps == pytest.approx(9.6)
    old = predict_at_start(snap, [], 4, 0.1).snapshot.vehicles[0]
    assert old.speed_mps == pytest.approx(13.78 - 4 * 0.113)
    # a vehicle a plan has had (SUMO drives it again, in a queue say) keeps its last acceleration
    again = predict_at_start(snap, [], 4, 0.1, lane_limits_mps=limits, never_planned=frozenset("bcd"))
    assert again.snapshot.vehicles[0].speed_mps == pytest.approx(13.78 - 4 * 0.113)


def test_a_vehicle_sumo_drives_behind_a_leader_is_held_back_by_it():
    # inserted behind a slower vehicle (NS.1 entered at 10.2 m/s behind a planned
    # one and did not speed up; predicted free, its first plan started 0.24 m ahead of it)
    follower = west("f", -40.0, speed=10.0)
    standing = west("s", -30.0, speed=0.0)                          # 5 m gap bumper to bumper
    beside = dataclasses.replace(west("b", -35.0, speed=0.0), lane_id="other")
    limits = {follower.lane_id: 13.89}
    new = frozenset({"f"})
    (f_alone,) = predict_at_start(snapshot(follower, step=4), [], 4, 0.1, lane_limits_mps=limits,
                                  never_planned=new).snapshot.vehicles
    f, s, _ = predict_at_start(snapshot(follower, standing, beside, step=4), [], 4, 0.1,
                               lane_limits_mps=limits, never_planned=new).snapshot.vehicles
    assert f_alone.speed_mps > 10.0                                  # free: speeds up
    assert f.speed_mps < 10.0 - 4 * 0.1 * 4.5 + 1e-9                 # behind the standing one: brakes
    assert f.speed_mps >= 10.0 - 4 * 0.1 * 9.0 - 1e-9                # at most SUMO's emergency braking
    assert f.x_m < s.x_m - s.length_m                                # and stays behind it
    # a vehicle on another lane is no leader, and a vehicle ahead of nothing goes on free
    f_beside, _ = predict_at_start(snapshot(follower, beside, step=4), [], 4, 0.1,
                                   lane_limits_mps=limits, never_planned=new).snapshot.vehicles
    assert f_beside.speed_mps == pytest.approx(f_alone.speed_mps)


def test_the_planner_plans_from_the_predicted_states_and_its_plan_starts_then():
    p = Planner(PlannerConfig(lead_steps=4, use_cbs=False), profile_sampler=ProfileDouble())
    p.set_map(crossing_map())
    first = p.plan(snapshot(west("a", -40.0, speed=10.0), step=8))
    (tr,) = first.plan.trajectories
    assert first.plan.step == 8 and tr.start_time_s == pytest.approx(1.2)   # 0.8 s + 4 steps
    # straight on (no plan yet), as SUMO drives a free vehicle: +0.26 m/s a step less the mean
    # dawdle of 0.065 m/s, the lane's limit far above
    assert tr.points_xy_m[0][0] == pytest.approx(-40.0 + 0.1 * sum(10.0 + 0.195 * j for j in (1, 2, 3, 4)))
    assert (first.report.lead_on_plan, first.report.lead_straight) == (0, 1)
    # four steps later the vehicle is where that plan's current trajectory has it ...
    at = tr.points_xy_m[0]
    nxt = p.plan(snapshot(dataclasses.replace(west("a", float(at[0])), y_m=float(at[1])), step=12))
    (tr2,) = nxt.plan.trajectories
    # ... and the next plan starts where the first one has it four steps on: no jump at the switch
    assert tr2.start_time_s == pytest.approx(1.6)
    assert np.allclose(tr2.points_xy_m[0], tr.points_xy_m[4], atol=1e-9)
    assert (nxt.report.lead_on_plan, nxt.report.lead_straight) == (1, 0)
    assert math.isclose(tr2.speeds_mps[0], tr.speeds_mps[4], abs_tol=1e-9)


def test_lead_steps_is_bounded():
    with pytest.raises(ValueError, match="lead_steps must be between 0 and 16"):
        PlannerConfig(lead_steps=17)


def test_with_a_lead_of_two_periods_the_plan_that_takes_over_on_the_way_places_the_vehicle():
    """lead_steps 8, plans every 4 steps: at 1.2 s the vehicle follows the plan that started then;
    the one published last starts at 1.6 s (where the first has it) and has it at 2.0 s."""
    first = _traj("a", 1.2, -30.0, 8.0, plan_id=1)
    second = t.Trajectory("a", 2, 1.6, 0.1, np.stack([-30.0 + 3.2 + 5.0 * np.arange(64) * 0.1,
                                                      np.full(64, -1.6)], axis=1), 7.9,
                          headings_rad=np.zeros(64), speeds_mps=np.full(64, 5.0))
    snap = snapshot(west("a", -30.0, speed=8.0), step=12)
    lead = predict_at_start(snap, [(1.2, {"a": first}), (1.6, {"a": second})], 8, 0.1)
    (st,) = lead.snapshot.vehicles
    assert lead.on_plan == ("a",) and (st.x_m, st.speed_mps) == pytest.approx((-30.0 + 3.2 + 2.0, 5.0))
    # a plan that leaves the vehicle out by then: straight on
    gone = predict_at_start(snap, [(1.2, {"a": first}), (1.6, {})], 8, 0.1)
    assert gone.straight == ("a",) and gone.snapshot.vehicles[0].x_m == pytest.approx(-30.0 + 6.4)
