import numpy as np
import pytest

from planner_node.coordination.conflicts import (
    FootprintModel,
    body_disks,
    detect_conflicts,
    trajectory_headings,
)
from planner_node.safety.fallback import (
    SLOW_MPS,
    SOURCE_FOLLOW,
    SOURCE_SAMPLE,
    SOURCE_YIELD,
    FallbackProfiles,
    resolve,
    speed_profiles,
    verify,
)
from planner_node.safety.yielding import FollowLimits

T, DT = 64, 0.1
TT = np.arange(T) * DT


def _line(x0, y0, vx, vy):
    return np.stack([x0 + vx * TT, y0 + vy * TT], axis=1)


def test_stopping_profiles_stop_inside_the_horizon_within_decel_bounds():
    prof = FallbackProfiles()
    s, stops = speed_profiles(13.89, 13.89, T, DT, prof)
    v = np.diff(s, axis=1) / DT
    assert stops.any()
    for row, stop in zip(v, stops, strict=True):
        decel = -np.diff(row) / DT
        assert decel.max() <= 9.0 + 1e-6
        if stop:
            assert row[-1] == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="deceleration"):
        FallbackProfiles(stop_decels_mps2=(12.0,))


def _resolve(cands, ok, paths, v0, heading0, order, obstacles=None, **kw):
    n = len(cands)
    return resolve(np.asarray(cands, float), np.asarray(ok), paths, np.asarray(v0, float), np.full(n, 13.89),
                   np.asarray(heading0, float), np.full(n, 5.0), np.full(n, 1.8), np.asarray(order),
                   FootprintModel(), DT, FallbackProfiles(), obstacles=obstacles, **kw)


def test_lower_priority_vehicle_yields_and_the_set_verifies():
    a = _line(-30, -1.6, 10, 0)     # east-bound, reaches the crossing at t = 3 s
    b = _line(1.6, -30, 0, 10)      # north-bound, same time
    model = FootprintModel()
    heading0 = np.array([0.0, np.pi / 2])
    assert verify(np.stack([a, b]), heading0, np.full(2, 5.0), np.full(2, 1.8), model) == 1
    paths = [np.array([[-30, -1.6], [100, -1.6]]), np.array([[1.6, -30], [1.6, 100]])]
    res = _resolve([a, b], [True, True], paths, [10, 10], heading0, [0, 1])
    assert res.source.tolist() == [SOURCE_SAMPLE, SOURCE_YIELD]
    assert np.array_equal(res.xy[0], a)
    assert verify(res.xy, heading0, np.full(2, 5.0), np.full(2, 1.8), model) == 0
    assert not res.unresolved.any()
    # the yielding vehicle stays on its path and never brakes harder than 9 m/s^2
    assert np.allclose(res.xy[1, :, 0], 1.6)
    v = np.hypot(*np.diff(res.xy[1], axis=0).T) / DT
    assert (-np.diff(v) / DT).max() <= 9.0


def test_the_candidates_conflicts_given_or_found_make_the_same_walk():
    # four east-bound vehicles each crossing one north-bound one; one sample invalid
    cands = ([_line(-30 - 8 * k, -1.6, 10, 0) for k in range(4)]
             + [_line(1.6, -30 - 8 * k, 0, 10) for k in range(4)])
    heads = np.array([0.0] * 4 + [np.pi / 2] * 4)
    paths = [np.array([c[0], c[0] + 300 * np.array([np.cos(h), np.sin(h)])])
             for c, h in zip(cands, heads, strict=True)]
    ok = np.array([True] * 8)
    ok[5] = False
    xy = np.stack(cands)
    found = detect_conflicts(body_disks(xy, trajectory_headings(xy, heads, np.full(8, 5.0)), np.full(8, 5.0),
                                        np.full(8, 1.8)), FootprintModel())
    assert found.count >= 4 and 5 in found.vehicles()     # the invalid one is in some of them
    args = (cands, ok, paths, [10.0] * 8, heads, np.argsort([0, 2, 4, 6, 1, 3, 5, 7]))
    walked = _resolve(*args)
    given = _resolve(*args, candidate_conflicts=found)
    for name in ("xy", "source", "unresolved", "order"):
        assert np.array_equal(getattr(walked, name), getattr(given, name)), name
    assert given.promotions == walked.promotions
    with pytest.raises(ValueError, match="candidate_conflicts"):
        _resolve(cands[:4], ok[:4], paths[:4], [10.0] * 4, heads[:4], np.arange(4), candidate_conflicts=found)


def test_invalid_sample_without_conflict_keeps_going_along_path():
    bad = np.full((T, 2), np.nan)
    bad[0] = (-30, -1.6)
    path = np.array([[-30, -1.6], [100, -1.6]])
    res = _resolve([bad], [False], [path], [10.0], [0.0], [0])
    assert res.source[0] == SOURCE_YIELD
    assert np.isfinite(res.xy).all()
    assert res.xy[0, -1, 0] > -30 + 10 * 5   # kept moving (did not stop)


def test_stuck_vehicle_is_promoted_and_the_other_yields():
    # a standing vehicle in the path of a higher-priority one: the mover must stop behind it instead
    standing = _line(10, 0, 0, 0)
    mover = _line(-20, 0, 10, 0)
    paths = [np.array([[-20, 0], [200, 0]]), np.array([[10, 0], [200, 0]])]
    res = _resolve([mover, standing], [True, True], paths, [10, 0], [0, 0], [0, 1])
    # a standing vehicle not yet committed is an obstacle (its hardest stop) for the mover already
    assert res.promotions == 0
    assert res.source[0] == SOURCE_YIELD
    assert verify(res.xy, np.zeros(2), np.full(2, 5.0), np.full(2, 1.8), FootprintModel()) == 0
    # with only the slow vehicles as obstacles (protect_uncommitted off), a 3 m/s vehicle ahead is
    # none before it commits; the mover's sample runs into it, so it cannot avoid the mover by any
    # profile and is promoted in front of it
    slow = _line(10, 0, 3, 0)
    res = _resolve([mover, slow], [True, True], paths, [10, 3], [0, 0], [0, 1], slow_obstacle_mps=SLOW_MPS)
    assert res.promotions >= 1
    assert res.source[0] == SOURCE_YIELD
    assert verify(res.xy, np.zeros(2), np.full(2, 5.0), np.full(2, 1.8), FootprintModel()) == 0
    # by default every uncommitted vehicle is one: the mover yields to it without a promotion
    res = _resolve([mover, slow], [True, True], paths, [10, 3], [0, 0], [0, 1])
    assert res.promotions == 0
    assert res.source.tolist() == [SOURCE_YIELD, SOURCE_SAMPLE]
    assert verify(res.xy, np.zeros(2), np.full(2, 5.0), np.full(2, 1.8), FootprintModel()) == 0


def _braking(x0, v0, decel, t_brake_s):
    """Positions along +x: brake at ``decel`` for ``t_brake_s``, then hold that speed."""
    v = np.maximum(v0 - decel * np.minimum(TT, t_brake_s), 0.0)
    s = np.concatenate([[0.0], np.cumsum((v[:-1] + v[1:]) * 0.5 * DT)])
    return np.stack([x0 + s, np.zeros(T)], axis=1)


def test_a_leader_does_not_brake_harder_than_the_vehicle_behind_can_follow():
    # measured at 8-lane MaxD, guidance only: a follower 1.8 m behind at 6.8 m/s, its leader's
    # sample braking hard (here 6 m/s^2 for 0.8 s). If the leader, walked first, took that sample,
    # not even the follower's hardest stop would be clear of it, the two would be promoted in front
    # of each other in turn, and the follower would be executed unresolved
    leader = _braking(6.8, 5.9, 6.0, 0.8)           # front 6.8 m ahead: a gap of 1.8 m
    follower = _line(0.0, 0, 6.8, 0)
    paths = [np.array([[6.8, 0.0], [300.0, 0.0]]), np.array([[0.0, 0.0], [300.0, 0.0]])]
    args = ([leader, follower], [True, True], paths, [5.9, 6.8], [0, 0], [0, 1])
    old = _resolve(*args, slow_obstacle_mps=SLOW_MPS)
    assert old.unresolved[1]
    assert verify(old.xy, np.zeros(2), np.full(2, 5.0), np.full(2, 1.8), FootprintModel()) == 1
    # the follower's hardest stop is an obstacle for the leader: its braking sample is not taken,
    # it keeps going, and the follower can stop behind it
    res = _resolve(*args)
    assert not res.unresolved.any()
    assert res.source[0] != SOURCE_SAMPLE
    assert verify(res.xy, np.zeros(2), np.full(2, 5.0), np.full(2, 1.8), FootprintModel()) == 0
    v_lead = np.hypot(*np.diff(res.xy[0], axis=0).T) / DT
    assert v_lead.min() >= 0.95 * 5.9 - 1e-6        # it does not brake (slows at most to its ladder's floor)


def _resolve_one(cand, v0, **kw):
    path = np.array([[-60.0, -1.6], [100.0, -1.6]])
    return resolve(np.asarray(cand, float)[None], np.array([True]), [path], np.array([v0]), np.array([13.89]),
                   np.zeros(1), np.full(1, 5.0), np.full(1, 1.8), np.array([0]), FootprintModel(), DT,
                   FallbackProfiles(), ref_paths=[path], follow=FollowLimits(), **kw)


def test_a_sample_past_its_hold_line_is_not_taken_and_the_follow_profile_stops_there():
    sample = _line(-40, -1.6, 8, 0)                      # 50 m in 6.3 s
    free = _resolve_one(sample, 8.0)
    assert free.source.tolist() == [SOURCE_SAMPLE]
    held = _resolve_one(sample, 8.0, hold_m=np.array([20.0]))
    assert held.source.tolist() == [SOURCE_FOLLOW]
    assert held.xy[0, :, 0].max() - (-40.0) <= 20.0 + 1e-6


def _crowd(seed, n=14):
    """n vehicles on the four approaches of a crossing, each along its lane at a random speed."""
    rng = np.random.default_rng(seed)
    cands, paths, v0, h0 = [], [], [], []
    for _ in range(n):
        ang = rng.choice([0, np.pi / 2, np.pi, -np.pi / 2])
        d = np.array([np.cos(ang), np.sin(ang)])
        start = -d * rng.uniform(5, 30) + np.array([-d[1], d[0]]) * rng.choice([-1.75, 1.75])
        v = rng.uniform(0, 12)
        cands.append(start + d * (v * TT)[:, None])
        paths.append(np.stack([start, start + 200 * d]))
        v0.append(v)
        h0.append(ang)
    return np.array(cands), paths, np.array(v0), np.array(h0)


def test_only_vehicles_left_in_a_conflict_are_reported_unresolved():
    # promotions walk vehicles again; a vehicle unresolved on an earlier walk and clear on the last
    # one was still reported (9 of these 60 crowds, if reported from any walk)
    model = FootprintModel()
    promoted = 0
    for seed in range(60):
        cands, paths, v0, h0 = _crowd(seed)
        n = len(cands)
        res = resolve(cands, np.ones(n, bool), paths, v0, np.full(n, 13.89), h0, np.full(n, 5.0),
                      np.full(n, 1.8), np.arange(n), model, DT, FallbackProfiles())
        promoted += res.promotions > 0
        bodies = body_disks(res.xy, trajectory_headings(res.xy, h0, np.full(n, 5.0)), np.full(n, 5.0),
                            np.full(n, 1.8), model.disks_per_vehicle)
        found = detect_conflicts(bodies, model)
        in_conflict = set(found.i.tolist()) | set(found.j.tolist())
        assert set(np.nonzero(res.unresolved)[0].tolist()) <= in_conflict, f"crowd {seed}"
    assert promoted >= 10, "the crowds must exercise promotions for this test to mean anything"


def _profile(x0, speeds):
    """(T, 2) points along the x axis from x0 with the per-step speeds ``speeds`` (T - 1,)."""
    return np.stack([x0 + np.concatenate([[0.0], np.cumsum(speeds) * DT]), np.zeros(T)], axis=1)


def test_a_follower_sample_that_would_leave_it_unable_to_stop_behind_its_leader_is_not_taken():
    """The unresolved follower measured at 8-lane MaxD: both samples are clear of each other over the whole
    horizon (at least 1.9 m), but the follower's, faster for the 0.4 s executed before the next
    query, ends 2.4 m behind the slower leader: from there its hardest stop comes within 1.6 m of
    the leader's hardest stop, so no plan of the next query could protect it."""
    tau = TT[1:]
    v_lead = np.clip(4.0 + 2.0 * (tau - 0.4), 4.0, 10.0)                 # slow now, faster later
    v_fol = np.where(tau < 0.4, 6.0, np.maximum(6.0 - 2.0 * (tau - 0.4), v_lead))
    lead, fol = _profile(20.0, v_lead), _profile(11.8, v_fol)
    heading0 = np.zeros(2)
    assert verify(np.stack([lead, fol]), heading0, np.full(2, 5.0), np.full(2, 1.8), FootprintModel()) == 0
    path = np.stack([np.arange(-50.0, 250.0), np.zeros(300)], axis=1)
    kw = dict(ref_paths=[path, path], follow=FollowLimits())
    plain = _resolve([lead, fol], [True, True], [path, path], [4.0, 6.0], heading0, [0, 1], **kw)
    assert plain.source.tolist() == [SOURCE_SAMPLE, SOURCE_SAMPLE]
    checked = _resolve([lead, fol], [True, True], [path, path], [4.0, 6.0], heading0, [0, 1],
                       leader=np.array([-1, 0]), **kw)
    assert checked.source[0] == SOURCE_SAMPLE and checked.source[1] != SOURCE_SAMPLE
    assert not checked.unresolved.any()
    assert verify(checked.xy, heading0, np.full(2, 5.0), np.full(2, 1.8), FootprintModel()) == 0
    # what the follower executes before the next query leaves it able to stop behind the leader
    # braking at 8 m/s^2 (1-D, bumper to bumper, with a few cm for the discrete stop)
    x_f, x_l = checked.xy[1, 4, 0], checked.xy[0, 4, 0]
    v_f = (checked.xy[1, 4, 0] - checked.xy[1, 3, 0]) / DT
    v_l = (checked.xy[0, 4, 0] - checked.xy[0, 3, 0]) / DT
    assert (x_l - 5.0 + v_l ** 2 / 16) - (x_f + v_f ** 2 / 16) >= 1.6 - 0.1
    # and without a committed leader (the leader index points at nobody) nothing changes
    alone = _resolve([lead, fol], [True, True], [path, path], [4.0, 6.0], heading0, [0, 1],
                     leader=np.array([-1, -1]), **kw)
    np.testing.assert_array_equal(alone.xy, plain.xy)
