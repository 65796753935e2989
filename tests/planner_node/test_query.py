import dataclasses
import math
import time

import numpy as np
import pytest

from dsip_ros import types as t
from planner_node.config import PlannerConfig
from planner_node.coordination.conflicts import FootprintModel
from planner_node.query import Planner, PlannerError
from planner_node.safety.fallback import verify
from tests.planner_node.planner_doubles import ProfileDouble, crossing_map, snapshot, south, west


def _planner(sampler=None, **cfg) -> Planner:
    p = Planner(PlannerConfig(**cfg), profile_sampler=ProfileDouble() if sampler is None else sampler)
    p.set_map(crossing_map())
    return p


def _verify(plan):
    xy = np.stack([tr.points_xy_m for tr in plan.trajectories])
    heading0 = np.array([tr.headings_rad[0] for tr in plan.trajectories])
    n = len(xy)
    return verify(xy, heading0, np.full(n, 5.0), np.full(n, 1.8), FootprintModel())


def on_exit(vid: str, x: float, speed: float = 13.0) -> t.VehicleState:
    """A vehicle on the exit lane of the west->east movement, past the junction."""
    return dataclasses.replace(west(vid, x, speed), lane_id="e_0", route_index=1)


# a follower on the exit lane closing in on a slower leader: no window orders them (they are past
# every zone), the sampler's free profiles conflict, and braking from 6 m/s takes the follower out
CLOSING_IN = (on_exit("lead", 22.0, 2.0), on_exit("fast", 8.0, 6.0))


def test_query_before_the_map_is_a_clear_error():
    with pytest.raises(PlannerError, match="map"):
        Planner(PlannerConfig(), profile_sampler=ProfileDouble()).plan(snapshot(west("a", -40)))


def test_crossing_vehicles_are_booked_apart_and_their_samples_are_executed():
    p = _planner()
    out = p.plan(snapshot(west("a", -30.0), south("b", -32.0), step=8))
    r = out.report
    assert r.window_booked == 2 and r.window_misses == 0 and r.sampled_trajectories == 2
    assert r.conflicts_found == 0 and r.fallbacks == 0 and r.verified_conflicts == 0
    assert {tr.source for tr in out.plan.trajectories} == {t.SOURCE_DIFFUSION}
    assert _verify(out.plan) == 0
    assert out.plan.step == 8 and out.plan.time_s == pytest.approx(0.8)
    tr = out.plan.trajectories[0]
    assert tr.num_points == 64 and tr.valid_until_s == pytest.approx(0.8 + 6.3)
    assert tr.points_xy_m[0].tolist() == [-30.0, -1.6]
    assert tr.speeds_mps is not None and tr.headings_rad is not None


def test_a_conflict_is_resolved_by_cbs_without_fallback():
    sampler = ProfileDouble()
    p = _planner(sampler, cbs_deterministic=True)
    out = p.plan(snapshot(*CLOSING_IN, step=8))
    r = out.report
    assert r.conflicts_found == 1 and r.conflicts_resolved == 1 and r.cbs_nodes_expanded >= 1
    assert r.verified_conflicts == 0 and r.fallbacks == 0 and r.low_level_calls >= 2
    assert {tr.source for tr in out.plan.trajectories} == {t.SOURCE_DIFFUSION}
    assert _verify(out.plan) == 0
    # the follower was drawn again with a space-time box ahead of it
    assert any(q.boxes for call in sampler.calls[1:] for q in call)


def test_without_cbs_the_walk_makes_the_plan_safe_and_counts_the_fallback():
    p = _planner(use_cbs=False)
    out = p.plan(snapshot(*CLOSING_IN))
    r = out.report
    assert r.cbs_nodes_expanded == 0
    assert r.fallback_ids == ("fast",) and r.fallbacks_total == 1     # the follower yields
    assert _verify(out.plan) == 0
    src = {tr.vehicle_id: tr.source for tr in out.plan.trajectories}
    assert src == {"lead": t.SOURCE_DIFFUSION, "fast": t.SOURCE_FALLBACK}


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


def test_a_verified_trajectory_is_kept_and_departed_vehicles_drop_out():
    sampler = ProfileDouble()
    p = _planner(sampler)
    first = p.plan(snapshot(west("a", -30.0), west("b", -60.0)))
    a1 = first.plan.trajectories[0]
    assert a1.vehicle_id == "a" and p.trajectories.kept_ids == {"a", "b"}
    # four steps on, a is where its trajectory has it and b has gone
    moved = dataclasses.replace(west("a", float(a1.points_xy_m[4, 0])), speed_mps=float(a1.speeds_mps[4]))
    out = p.plan(snapshot(moved, step=4))
    (a2,) = out.plan.trajectories
    assert out.report.kept_trajectories == 1 and out.report.sampled_trajectories == 0
    assert len(sampler.calls) == 1                       # nothing was drawn for the second query
    assert np.allclose(a2.points_xy_m[:60], a1.points_xy_m[4:64])
    assert p.trajectories.kept_ids == {"a"} and set(p._slots.bookings) == {"a"}


def test_speeds_come_from_the_executed_displacement_when_the_previous_step_is_known():
    sampler = ProfileDouble()
    p = _planner(sampler)
    # SUMO reports 6.6 m/s (lane speed clamp) but the vehicle moved 1.3 m in the last 0.1 s step
    p.note_positions(7, {"a": (-31.3, -1.6)})
    p.plan(snapshot(dataclasses.replace(west("a", -30.0), speed_mps=6.6), step=8))
    assert sampler.calls[-1][0].v0_mps == pytest.approx(13.0)
    p = _planner(sampler)
    p.note_positions(7, {"a": (-31.3, -1.6)})
    p.plan(snapshot(dataclasses.replace(west("a", -30.0), speed_mps=6.6), step=12))     # stale: reported
    assert sampler.calls[-1][0].v0_mps == pytest.approx(6.6)


def test_an_invalid_sample_is_never_executed():
    class Wild(ProfileDouble):
        def profile(self, query):
            s = super().profile(query)
            s[10:] += 6.0              # a jump of 6 m in one step: far beyond any speed bound
            return s

    p = _planner(Wild())
    out = p.plan(snapshot(west("a", -30.0)))
    (tr,) = out.plan.trajectories
    assert tr.source == t.SOURCE_FALLBACK and out.report.fallback_ids == ("a",)
    assert out.report.raw_valid_samples == 0
    assert np.allclose(tr.points_xy_m[:, 1], -1.6)    # the fallback follows the lane
    assert tr.speeds_mps.max() <= 13.89 + 1e-6


def test_the_shipped_prior_plans_the_same_twice_and_cbs_deterministic_ignores_the_clock():
    """cbs_deterministic: only cbs_max_expansions bounds the search, whatever the clock says."""
    class Slow:                          # a machine where every clock read is one second later
        def __init__(self):
            self.now = 0.0

        def __call__(self):
            self.now += 1.0
            return self.now

    from planner_node.sampling.trajectories import build_profile_sampler

    sampler = build_profile_sampler(PlannerConfig())
    states = [snapshot(west("a", -30.0), south("b", -32.0), *CLOSING_IN, step=8),
              snapshot(west("a", -24.0, speed=11.0), south("b", -26.0), step=12)]
    plans = []
    for clock in (Slow(), time.perf_counter):
        p = Planner(PlannerConfig(cbs_deterministic=True), clock=clock, profile_sampler=sampler)
        p.set_map(crossing_map())
        outs = [p.plan(s) for s in states]
        assert all(o.report.verified_conflicts == 0 for o in outs)
        plans.append([np.stack([tr.points_xy_m for tr in o.plan.trajectories]) for o in outs])
    assert all(np.array_equal(a, b) for a, b in zip(*plans, strict=True))
    # with the wall-clock budget, the slow machine runs out of it before the first expansion
    p = Planner(PlannerConfig(), clock=Slow(), profile_sampler=ProfileDouble())
    p.set_map(crossing_map())
    r = p.plan(snapshot(*CLOSING_IN, step=8)).report
    assert r.conflicts_found == 1 and r.cbs_nodes_expanded == 0


def test_the_report_has_the_query_cpu_time_from_the_cpu_clock():
    """cpu_ms is the CPU clock's difference over the query, apart from the wall clock's latency
    (a planner that waits for a CPU has the first well below the second)."""
    ticks = iter(np.arange(1000) * 0.001)          # 1 ms of CPU per read
    p = Planner(PlannerConfig(use_cbs=False), cpu_clock=lambda: float(next(ticks)),
                profile_sampler=ProfileDouble())
    p.set_map(crossing_map())
    report = p.plan(snapshot(west("a", -30.0), south("b", -32.0))).report
    assert report.cpu_ms == pytest.approx(1.0)     # two reads: at the start and at the end
    assert math.isfinite(report.latency_ms) and report.latency_ms != report.cpu_ms
    default = _planner(use_cbs=False).plan(snapshot(west("a", -30.0))).report      # time.thread_time
    assert 0 < default.cpu_ms <= default.latency_ms * 1.05 + 1.0


def test_released_vehicles_too_close_for_sumo_are_predicted_braking():
    from planner_node.intake.confirmation import ConfirmationSettings, MapIndex, confirm
    from planner_node.intake.handover import SUMO_DECEL_MPS2
    from planner_node.safety.obstacles import constant_velocity_prediction

    index = MapIndex(crossing_map())
    # "close" is 2 m behind "lead" (bumper to bumper) at 13 m/s, released (62 m into its lane, past
    # release_by_m): the prediction wants 1.5 + 0.3 * 13 = 5.4 m
    close, lead, far = on_exit("close", 67.0), on_exit("lead", 74.0), on_exit("far", 90.0)
    c = confirm(snapshot(close, lead, far), index, ConfirmationSettings())
    assert {s.id for s in c.released} == {"close", "lead", "far"}
    assert c.released_braking == frozenset({"close"})
    pts = constant_velocity_prediction(close, 64, 0.1, SUMO_DECEL_MPS2)
    travel = pts[:, 0] - 67.0
    assert travel[-1] == pytest.approx(13.0 ** 2 / (2 * SUMO_DECEL_MPS2), abs=1e-6)   # stops, holds
    assert np.all(np.diff(travel) >= -1e-12)
    assert constant_velocity_prediction(close, 64, 0.1)[-1, 0] == pytest.approx(67.0 + 13.0 * 6.3)


@pytest.mark.parametrize(("protect", "expected"), [(True, math.inf), (False, 2.0)])
def test_protect_uncommitted_sets_which_vehicles_the_walk_protects(monkeypatch, protect, expected):
    from planner_node.safety import fallback

    seen = []
    original = fallback.resolve

    def recording(*args, **kwargs):
        seen.append(kwargs["slow_obstacle_mps"])
        return original(*args, **kwargs)

    monkeypatch.setattr(fallback, "resolve", recording)
    p = _planner(use_cbs=False, protect_uncommitted=protect, slow_obstacle_mps=2.0)
    p.plan(snapshot(west("a", -30.0), south("b", -32.0)))
    assert seen == [expected]


def test_query_deadline_must_be_a_finite_non_negative_number():
    for bad in (-0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match="query_deadline_s"):
            PlannerConfig(query_deadline_s=bad)


def test_a_vehicle_held_back_from_release_is_planned_and_counted():
    from planner_node.report import PlannerStats

    p = _planner()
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


def test_a_query_reports_each_stage_in_order():
    from planner_node.report import STAGES

    r = _planner().plan(snapshot(west("a", -30.0), south("b", -32.0))).report
    assert tuple(name for name, _ in r.stage_ms) == STAGES
