import dataclasses
import functools
import math

import numpy as np
import pytest

from dsip_ros import types as t
from planner_node.config import PlannerConfig
from planner_node.conflicts import FootprintModel
from planner_node.fallback import verify
from planner_node.query import Planner, PlannerError
from tests.planner_node.planner_doubles import (
    SpeedScaleDouble,
    apart_map,
    crossing_map,
    snapshot,
    south,
    west,
)

# the stop-line reservations and phases of the dsip-phases variant, which these tests exercise
PhasesConfig = functools.partial(PlannerConfig, coordination="phases")


def _planner(**cfg):
    p = Planner(PhasesConfig(**cfg), SpeedScaleDouble())
    p.set_map(crossing_map())
    return p


def _verify(plan):
    xy = np.stack([tr.points_xy_m for tr in plan.trajectories])
    heading0 = np.array([tr.headings_rad[0] for tr in plan.trajectories])
    n = len(xy)
    return verify(xy, heading0, np.full(n, 5.0), np.full(n, 1.8), FootprintModel())


def test_query_before_the_map_is_a_clear_error():
    with pytest.raises(PlannerError, match="map"):
        Planner(PhasesConfig(), SpeedScaleDouble()).plan(snapshot(west("a", -40)))


def test_crossing_conflict_is_resolved_by_cbs_without_fallback():
    # CBS on its own (the reservations would hold the later vehicle at its zone: tested apart)
    p = _planner(cbs_budget_s=5.0, reservation=False)
    out = p.plan(snapshot(west("a", -30.0), south("b", -32.0), step=8))
    r = out.report
    assert r.conflicts_found == 1 and r.conflicts_resolved == 1
    assert r.verified_conflicts == 0 and r.fallbacks == 0
    assert {tr.source for tr in out.plan.trajectories} == {t.SOURCE_DIFFUSION}
    assert _verify(out.plan) == 0
    assert out.plan.step == 8 and out.plan.time_s == pytest.approx(0.8)
    tr = out.plan.trajectories[0]
    assert tr.num_points == 64 and tr.valid_until_s == pytest.approx(0.8 + 6.3)
    assert tr.points_xy_m[0].tolist() == [-30.0, -1.6]
    assert tr.speeds_mps is not None and tr.headings_rad is not None


def test_without_cbs_the_fallback_makes_the_plan_safe_and_is_counted():
    p = _planner(use_cbs=False, reservation=False)
    out = p.plan(snapshot(west("a", -30.0), south("b", -32.0)))
    r = out.report
    assert r.conflicts_found == 1 and r.cbs_nodes_expanded == 0
    assert r.fallback_ids == ("b",)       # a is closer to its junction exit: b yields
    assert r.fallbacks_total == 1
    assert _verify(out.plan) == 0
    src = {tr.vehicle_id: tr.source for tr in out.plan.trajectories}
    assert src == {"a": t.SOURCE_DIFFUSION, "b": t.SOURCE_FALLBACK}


def test_bad_states_are_excluded_and_reported_while_others_are_planned():
    p = _planner()
    bad = dataclasses.replace(west("nan", -50.0), speed_mps=math.nan)
    unknown = dataclasses.replace(south("lost", -50.0), lane_id="ghost")
    out = p.plan(snapshot(west("a", -30.0), bad, unknown))
    assert [tr.vehicle_id for tr in out.plan.trajectories] == ["a"]
    assert {e.vehicle_id for e in out.report.excluded} == {"nan", "lost"}
    assert out.report.vehicles_active == 3 and out.report.vehicles_planned == 1


def test_excluded_vehicle_is_an_obstacle_for_the_others():
    p = _planner()
    # standing vehicle with an unknown lane right in a's path
    blocker = dataclasses.replace(west("blk", -5.0, speed=0.0), lane_id="ghost")
    out = p.plan(snapshot(west("a", -30.0), blocker))
    a = out.plan.trajectories[0]
    assert a.source == t.SOURCE_FALLBACK
    assert a.points_xy_m[:, 0].max() < -5.0 - 5.0 - 1.5


def test_departed_vehicles_drop_out_and_warm_starts_follow_the_previous_plan():
    calls = []

    class Spy(SpeedScaleDouble):
        def plan(self, batch):
            calls.append(batch)
            return super().plan(batch)

    p = Planner(PhasesConfig(), Spy())
    p.set_map(crossing_map())
    first = p.plan(snapshot(west("a", -30.0), west("b", -60.0)))
    a1 = first.plan.trajectories[0]
    moved = west("a", float(a1.points_xy_m[4, 0]))
    p.plan(snapshot(moved, step=4))
    batch = calls[-1]
    assert batch.vehicle_ids == ("a",)
    assert batch.warm_mask.tolist() == [True]
    assert np.allclose(batch.warm_start_xy_m[0, :60], a1.points_xy_m[4:64])


def test_follower_goal_stays_behind_the_leader_goal():
    from planner_node.confirmation import ConfirmationSettings, MapIndex, confirm
    from planner_node.query import FOLLOW_SPACING_M, follow_leaders

    c = confirm(snapshot(west("lead", -40.0, speed=2.0), west("follow", -50.0, speed=13.0)),
                MapIndex(crossing_map()), ConfirmationSettings())
    lead, follow = follow_leaders(c.tasks)
    assert lead.goal_xy_m[0] == c.tasks[0].goal_xy_m[0]
    assert follow.goal_xy_m[0] <= lead.goal_xy_m[0] - 5.0 - FOLLOW_SPACING_M + 1.0
    assert follow.goal_xy_m[0] < c.tasks[1].goal_xy_m[0]


def test_goal_indices_are_each_tasks_nearest_path_point_batched_or_not():
    from planner_node.confirmation import ConfirmationSettings, MapIndex, confirm
    from planner_node.query import goal_indices

    c = confirm(snapshot(west("lead", -40.0, speed=2.0), west("follow", -50.0, speed=13.0),
                         south("s", -45.0, speed=8.0)),
                MapIndex(crossing_map()), ConfirmationSettings())
    one_by_one = [int(np.argmin(((tk.path_xy_m - tk.goal_xy_m) ** 2).sum(axis=1))) for tk in c.tasks]
    assert goal_indices(c.tasks).tolist() == one_by_one
    assert len(set(one_by_one)) > 1         # the vehicles' goals lie at different points of their paths
    # paths of different lengths: task by task, the same answer
    short = dataclasses.replace(c.tasks[0], path_xy_m=c.tasks[0].path_xy_m[:40])
    mixed = [short, *c.tasks[1:]]
    assert goal_indices(mixed).tolist() == [
        int(np.argmin(((tk.path_xy_m - tk.goal_xy_m) ** 2).sum(axis=1))) for tk in mixed]
    assert goal_indices([]).shape == (0,)


def test_speeds_come_from_the_executed_displacement_when_the_previous_step_is_known():
    calls = []

    class Spy(SpeedScaleDouble):
        def plan(self, batch):
            calls.append(batch)
            return super().plan(batch)

    p = Planner(PhasesConfig(), Spy())
    p.set_map(crossing_map())
    # SUMO reports 6.6 m/s (lane speed clamp) but the vehicle moved 1.3 m in the last 0.1 s step
    p.note_positions(7, {"a": (-31.3, -1.6)})
    p.plan(snapshot(dataclasses.replace(west("a", -30.0), speed_mps=6.6), step=8))
    assert calls[-1].start_speed_mps[0] == pytest.approx(13.0)
    p.plan(snapshot(dataclasses.replace(west("a", -20.0), speed_mps=6.6), step=12))   # stale: reported
    assert calls[-1].start_speed_mps[0] == pytest.approx(6.6)


def test_an_invalid_sample_is_never_executed():
    class Wild(SpeedScaleDouble):
        def plan(self, batch):
            out = super().plan(batch)
            out[:, 10:, 1] += 6.0          # leaves its lane sideways: must not be executed
            return out

    p = Planner(PhasesConfig(refine_samples=False), Wild())
    p.set_map(crossing_map())
    out = p.plan(snapshot(west("a", -30.0)))
    (tr,) = out.plan.trajectories
    assert tr.source == t.SOURCE_FALLBACK and out.report.fallback_ids == ("a",)
    assert np.allclose(tr.points_xy_m[:, 1], -1.6)    # the fallback follows the lane
    # with refinement (the default) the sample's progress is kept and put back on the lane
    p = Planner(PhasesConfig(), Wild())
    p.set_map(crossing_map())
    (tr,) = p.plan(snapshot(west("a", -30.0))).plan.trajectories
    assert tr.source == t.SOURCE_DIFFUSION
    assert np.allclose(tr.points_xy_m[:, 1], -1.6)


def test_deterministic_cbs_does_not_depend_on_the_machine_speed():
    """cbs_deterministic: only cbs_max_expansions bounds the search, whatever the clock says."""
    class Slow:                          # a machine where every clock read is one second later
        def __init__(self):
            self.now = 0.0

        def __call__(self):
            self.now += 1.0
            return self.now

    states = snapshot(west("a", -30.0), south("b", -32.0), step=8)
    plans = []
    for clock in (Slow(), __import__("time").perf_counter):
        p = Planner(PhasesConfig(cbs_deterministic=True), SpeedScaleDouble(), clock=clock)
        p.set_map(crossing_map())
        out = p.plan(states)
        assert out.report.conflicts_resolved == 1 and not out.report.budget_exceeded
        plans.append(np.stack([tr.points_xy_m for tr in out.plan.trajectories]))
    assert np.array_equal(plans[0], plans[1])
    # with the wall-clock budget, the slow machine runs out of it before the first expansion
    p = Planner(PhasesConfig(), SpeedScaleDouble(), clock=Slow())
    p.set_map(crossing_map())
    assert p.plan(states).report.budget_exceeded


def test_the_report_has_the_query_cpu_time_from_the_cpu_clock():
    """cpu_ms is the CPU clock's difference over the query, apart from the wall clock's latency
    (a planner that waits for a CPU has the first well below the second)."""
    ticks = iter(np.arange(1000) * 0.001)          # 1 ms of CPU per read
    p = Planner(PhasesConfig(use_cbs=False), SpeedScaleDouble(), cpu_clock=lambda: float(next(ticks)))
    p.set_map(crossing_map())
    report = p.plan(snapshot(west("a", -30.0), south("b", -32.0))).report
    assert report.cpu_ms == pytest.approx(1.0)     # two reads: at the start and at the end
    assert math.isfinite(report.latency_ms) and report.latency_ms != report.cpu_ms
    default = _planner(use_cbs=False).plan(snapshot(west("a", -30.0))).report      # time.thread_time
    assert 0 < default.cpu_ms <= default.latency_ms * 1.05 + 1.0


def test_with_reservations_the_later_vehicle_stops_before_its_zone_and_the_report_counts_it():
    p = _planner(use_cbs=False, phases=False)     # first come, first served
    # b reaches its stop line first (its crossing is 3.4 m into the box, a's 6.6 m)
    out = p.plan(snapshot(west("a", -30.0), south("b", -32.0)))
    r = out.report
    assert r.admitted == 2 and r.admissions == 2 and r.holding == 1
    assert _verify(out.plan) == 0
    zone_in = p._reservations.table.zone_in[1, 0]      # a's zone with b, from the junction entry
    a = next(tr for tr in out.plan.trajectories if tr.vehicle_id == "a")
    assert a.points_xy_m[:, 0].max() <= -5.0 + zone_in - 0.5 + 0.05
    assert r.fallback_ids == ("a",)     # the double ignores the hold line: its sample is not taken


def test_released_vehicles_too_close_for_sumo_are_predicted_braking():
    from planner_node.confirmation import ConfirmationSettings, MapIndex, confirm
    from planner_node.handover import SUMO_DECEL_MPS2
    from planner_node.query import _cv_prediction

    def on_exit(vid, x, speed):
        return dataclasses.replace(west(vid, x, speed), lane_id="e_0", route_index=1)

    index = MapIndex(crossing_map())
    # "close" is 2 m behind "lead" (bumper to bumper) at 13 m/s, released (62 m into its lane, past
    # release_by_m): the prediction wants 1.5 + 0.3 * 13 = 5.4 m
    close, lead, far = on_exit("close", 67.0, 13.0), on_exit("lead", 74.0, 13.0), on_exit("far", 90.0, 13.0)
    c = confirm(snapshot(close, lead, far), index, ConfirmationSettings())
    assert {s.id for s in c.released} == {"close", "lead", "far"}
    assert c.released_braking == frozenset({"close"})
    pts = _cv_prediction(close, 64, 0.1, SUMO_DECEL_MPS2)
    travel = pts[:, 0] - 67.0
    assert travel[-1] == pytest.approx(13.0 ** 2 / (2 * SUMO_DECEL_MPS2), abs=1e-6)   # stops, holds
    assert np.all(np.diff(travel) >= -1e-12)
    assert _cv_prediction(close, 64, 0.1)[-1, 0] == pytest.approx(67.0 + 13.0 * 6.3)


def test_warm_start_is_dropped_when_the_goal_moved():
    p = _planner(use_cbs=False, reservation=False)
    first = p.plan(snapshot(west("a", -60.0), step=0))
    assert first.plan.trajectories[0].source == t.SOURCE_DIFFUSION
    task = next(iter(p._prev))
    assert task == "a"
    from planner_node.confirmation import confirm
    x4 = float(p._prev["a"][1][4, 0])          # where the plan puts a after 0.4 s
    tasks = confirm(snapshot(west("a", x4), step=4), p.index, p.config.confirmation()).tasks
    _, ok = p._warm(tasks, 0.4)
    assert ok.tolist() == [True]
    moved = [dataclasses.replace(tasks[0], goal_xy_m=tasks[0].goal_xy_m + np.array([30.0, 0.0]))]
    _, ok = p._warm(moved, 0.4)
    assert ok.tolist() == [False]


def test_with_phases_only_one_of_two_crossing_movements_is_admitted_and_planner_json_counts_it():
    from planner_node.node import PlannerStats

    p = _planner(use_cbs=False)                    # phases are on by default
    # both can still stop before their stop lines: only the active phase's vehicle is admitted
    out = p.plan(snapshot(west("a", -16.0, speed=6.0), south("b", -14.0, speed=6.0)))
    r = out.report
    assert r.phase >= 0 and r.admitted == 1 and r.forced_admissions == 0
    assert _verify(out.plan) == 0
    table = p._reservations.table
    (waiting,) = [tr for tr in out.plan.trajectories
                  if p._reservations._admitted.get(tr.vehicle_id) is None]
    k = 1 if waiting.vehicle_id == "a" else 0
    # it stays before its stop line (a: along x, b: along y; the junction box starts at -5)
    along = waiting.points_xy_m[:, 0] if k == 1 else waiting.points_xy_m[:, 1]
    assert along.max() <= -5.0 + table.stop_u_m[k] + 0.05
    stats = PlannerStats()
    stats.add(r)
    stats.add(dataclasses.replace(r, phase=r.phase + 1, revoked_admissions=2))
    stats.add(dataclasses.replace(r, phase=r.phase + 1, phase_preemptions=1))
    d = stats.to_json_dict(p.config)
    assert d["phases"] is True and d["phase_switches"] == 1 and d["reservation_revoked_admissions"] == 2
    assert r.phase_preemptions == 0 and d["phase_preemptions"] == 1
    # the phases by name, in the order the reports index them: one per movement on the crossing map
    names = p.phase_movements()
    assert len(names) == 2 and all(len(ph) == 1 for ph in names)
    assert {ph[0].split("->")[0] for ph in names} == {"s_0", "w_0"}
    # the active phase is the admitted vehicle's (a drives on w_0, b on s_0)
    assert names[r.phase][0].startswith("w_0" if waiting.vehicle_id == "b" else "s_0")


@pytest.mark.parametrize(("protect", "expected"), [(True, math.inf), (False, 2.0)])
def test_protect_uncommitted_sets_which_vehicles_the_walk_protects(monkeypatch, protect, expected):
    from planner_node import fallback

    seen = []
    original = fallback.resolve

    def recording(*args, **kwargs):
        seen.append(kwargs["slow_obstacle_mps"])
        return original(*args, **kwargs)

    monkeypatch.setattr(fallback, "resolve", recording)
    p = _planner(use_cbs=False, reservation=False, protect_uncommitted=protect, slow_obstacle_mps=2.0)
    p.plan(snapshot(west("a", -30.0), south("b", -32.0)))
    assert seen == [expected]


def test_with_hold_splice_a_far_held_vehicle_executes_its_sample_and_stays_before_its_line():
    # first come, first served: b is admitted, a holds; a is 60 m out at 10 m/s, far from braking
    snap = snapshot(west("a", -60.0), south("b", -32.0))
    capped = _planner(use_cbs=False, phases=False)
    out = capped.plan(snap)
    hold_x = -5.0 + capped._reservations.table.zone_in[1, 0] - 0.5
    a = next(tr for tr in out.plan.trajectories if tr.vehicle_id == "a")
    assert a.source == t.SOURCE_FALLBACK        # the double ignores the line: its sample is not taken
    p = _planner(use_cbs=False, phases=False, hold_splice=True)
    out = p.plan(snap)
    assert out.report.holding == 1 and out.report.fallbacks == 0
    a = next(tr for tr in out.plan.trajectories if tr.vehicle_id == "a")
    assert a.source == t.SOURCE_DIFFUSION
    assert a.points_xy_m[:, 0].max() <= hold_x + 0.05
    assert _verify(out.plan) == 0
    assert out.report.free_goal_holds == 1 and out.report.free_goal_samples == 1
    from planner_node.node import PlannerStats

    stats = PlannerStats()
    stats.add(out.report)
    d = stats.to_json_dict(p.config)
    assert d["hold_splice"] is True and d["hold_free_goals"] == 1 and d["hold_free_goal_samples"] == 1


def test_cbs_time_left_leaves_the_walk_its_time_before_the_deadline():
    from planner_node.query import TAIL_S_PER_VEHICLE, cbs_time_left_s

    # no deadline: the budget counts from the query's start
    assert cbs_time_left_s(0.25, 0.0, 0.1, 300, (0.001,)) == (pytest.approx(0.15), False)
    # a light query: the walk fits after the full budget, nothing is cut
    left, cut = cbs_time_left_s(0.25, 0.35, 0.1, 100, (0.0002, 0.0004))
    assert left == pytest.approx(0.15) and not cut
    # 300 vehicles at 0.6 ms each (the largest of the history counts): CBS must end at 0.17 s
    left, cut = cbs_time_left_s(0.25, 0.35, 0.1, 300, (0.0005, 0.0006, 0.0004))
    assert left == pytest.approx(0.35 - 0.1 - 0.18) and cut
    # before any history the default rate is assumed; past the deadline nothing is left
    left, cut = cbs_time_left_s(0.25, 0.35, 0.1, 300, ())
    assert left == pytest.approx(0.25 - 300 * TAIL_S_PER_VEHICLE) and left < 0 and cut


def test_a_deadline_cut_is_reported_and_the_plan_is_still_verified():
    states = snapshot(west("a", -30.0), south("b", -32.0), step=8)
    # a deadline no query can meet: CBS gets no time, the walk makes the plan safe, the cut is counted
    p = _planner(cbs_budget_s=5.0, reservation=False, query_deadline_s=1e-6)
    out = p.plan(states)
    r = out.report
    assert r.deadline_cut and r.cbs_budget_ms < 0 and r.cbs_nodes_expanded == 0
    assert r.conflicts_found == 1 and r.verified_conflicts == 0 and r.fallbacks == 1
    assert _verify(out.plan) == 0
    # without a deadline the same query is solved by CBS, with the budget it was given reported
    p = _planner(cbs_budget_s=5.0, reservation=False, query_deadline_s=0.0)
    r = p.plan(states).report
    assert not r.deadline_cut and 0 < r.cbs_budget_ms <= 5000.0
    assert r.conflicts_resolved == 1 and r.fallbacks == 0


def test_query_deadline_must_be_a_finite_non_negative_number():
    for bad in (-0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match="query_deadline_s"):
            PlannerConfig(query_deadline_s=bad)


def test_a_vehicle_held_back_from_release_is_planned_and_counted():
    from planner_node.config import PlannerConfig
    from planner_node.node import PlannerStats

    def on_exit(vid, x, speed=13.0):
        return dataclasses.replace(west(vid, x, speed), lane_id="e_0", route_index=1)

    p = _planner(reservation=False)
    # "close" 43 m into its exit lane, 1.6 m behind "lead": SUMO would brake it at about 4 m/s^2
    out = p.plan(snapshot(on_exit("lead", 53.0), on_exit("close", 46.4), west("a", -40.0)))
    assert out.report.release_holds == 1 and out.report.close_releases == 0
    assert {tr.vehicle_id for tr in out.plan.trajectories} == {"close", "a"}     # "lead" is SUMO's
    far = p.plan(snapshot(on_exit("lead", 75.0), on_exit("close", 68.4), step=4))
    assert far.report.release_holds == 0 and far.report.close_releases == 1
    # released once, released for good (a fresh planner would hold it again: 1.6 m at 43 m in)
    again = p.plan(snapshot(on_exit("lead", 53.0), on_exit("close", 46.4), step=8))
    assert again.report.release_holds == 0 and again.plan.trajectories == ()
    stats = PlannerStats()
    stats.add(out.report)
    stats.add(far.report)
    summary = stats.to_json_dict(PlannerConfig())
    assert summary["release_holds"] == 1 and summary["close_releases"] == 1


@pytest.mark.parametrize(("assist_free_movements", "expected"),
                         [(True, t.SOURCE_FALLBACK), (False, t.SOURCE_DIFFUSION)])
def test_on_a_movement_that_crosses_nothing_the_faster_start_replaces_a_crawling_sample(
        assist_free_movements, expected):
    # the low level accelerates at 0.3 m/s^2 only (the prior's samples on a free lane); the
    # car-following profile gets off at 2.6 m/s^2, 1.15 m further in the first second. No
    # reservation admits the vehicle (its movement crosses nothing) and it is faster than 2 m/s,
    # so before assist_free_movements it executed the crawling sample
    cfg = PhasesConfig(use_cbs=False, assist_free_movements=assist_free_movements)
    p = Planner(cfg, SpeedScaleDouble(accels=(0.3,)))
    p.set_map(apart_map())
    state = t.VehicleState(id="a", x_m=-12.0, y_m=-5.0, heading_rad=0.0, speed_mps=5.0, accel_mps2=0.0,
                           lane_id="w_0", route_edges=("w", "e"), route_index=0)
    out = p.plan(snapshot(state))
    (tr,) = out.plan.trajectories
    assert tr.source == expected
    assert out.report.fallbacks == (1 if expected == t.SOURCE_FALLBACK else 0)
    gone_1s_m = float(np.hypot(*(tr.points_xy_m[10] - tr.points_xy_m[0])))
    if assist_free_movements:
        assert gone_1s_m > 5.0 + 0.5 * 2.0        # off at more than 2 m/s^2
    else:
        assert gone_1s_m < 5.0 + 0.5 * 0.5        # the sample's 0.3 m/s^2
    from planner_node.node import PlannerStats

    stats = PlannerStats()
    stats.add(out.report)
    assert stats.to_json_dict(p.config)["assist_free_movements"] is assist_free_movements
