"""Car-following profiles of yielding vehicles (planner_node.safety.yielding) and their use in the
fallback."""

import numpy as np
import pytest

from planner_node.coordination.conflicts import FootprintModel, body_disks, trajectory_headings
from planner_node.safety.fallback import SOURCE_FOLLOW, SOURCE_SAMPLE, FallbackProfiles, resolve, verify
from planner_node.safety.yielding import (
    FollowLimits,
    arc_lengths,
    blocker_ceilings,
    curve_speed_envelope,
    curve_speed_envelopes,
    follow_profile,
    project,
)

T, DT = 64, 0.1
TT = np.arange(T) * DT
LIM = FollowLimits()


def _bodies(xy, heading0):
    xy = np.asarray(xy, float)
    n = len(xy)
    h = trajectory_headings(xy, np.asarray(heading0, float), np.full(n, 5.0))
    return body_disks(xy, h, np.full(n, 5.0), np.full(n, 1.8)), h


def test_projection_onto_a_bent_path():
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    dense = np.concatenate([np.stack([np.arange(0, 10, 1.0), np.zeros(10)], 1),
                            np.stack([np.full(11, 10.0), np.arange(0, 11, 1.0)], 1)])
    cum = arc_lengths(dense)
    s, lat, tan = project(dense, cum, np.array([[4.0, 1.0], [11.0, 6.0]]))
    assert s == pytest.approx([4.0, 16.0]) and lat == pytest.approx([1.0, 1.0])
    assert np.allclose(tan, [[1, 0], [0, 1]])
    assert arc_lengths(path)[-1] == pytest.approx(20.0)


def test_profile_without_ceiling_accelerates_to_the_limit_and_respects_the_wish():
    s = follow_profile(5.0, 13.89, None, np.full(T, np.inf), DT, LIM)
    v = np.diff(s) / DT
    assert v.max() == pytest.approx(13.89, abs=1e-6)
    assert (np.diff(np.concatenate([[5.0], v])) / DT).max() <= LIM.accel_mps2 + 1e-6
    wish = np.full(T, 3.0)
    s_w = follow_profile(3.0, 13.89, wish, np.full(T, np.inf), DT, LIM)
    assert np.allclose(np.diff(s_w) / DT, 3.0)


def test_profile_stops_before_a_static_ceiling_within_the_decel_bounds():
    ceiling = np.full(T, 30.0)
    s = follow_profile(13.0, 13.89, None, ceiling, DT, LIM)
    assert s.max() <= 30.0 + 1e-9
    v = np.concatenate([[13.0], np.diff(s) / DT])
    assert (-np.diff(v) / DT).max() <= LIM.max_decel_mps2 + 1e-6
    assert v[-1] == pytest.approx(0.0, abs=1e-6)


def test_leader_on_the_path_gives_a_ceiling_with_its_stopping_distance():
    path = np.stack([np.arange(0, 120, 1.0), np.zeros(120)], 1)
    lead = np.stack([30 + 10 * TT, np.zeros(T)], 1)[None]            # front bumper 30 m ahead, 10 m/s
    bodies, heads = _bodies(lead, [0.0])
    c = blocker_ceilings(path, 0.0, bodies.corners, heads, np.full((1, T), 10.0), 0.9, 1.6, LIM)
    rear = 30 + 10 * TT - 5.0
    assert np.allclose(c[0], rear - 1.6 - LIM.buffer_m + 10.0 ** 2 / (2 * LIM.decel_mps2))
    # a vehicle on the next lane (3.5 m to the side) does not bound the path
    side = np.stack([30 + 10 * TT, np.full(T, 3.5)], 1)[None]
    bodies, heads = _bodies(side, [0.0])
    c = blocker_ceilings(path, 0.0, bodies.corners, heads, np.full((1, T), 10.0), 0.9, 1.6, LIM)
    assert np.isinf(c).all()


def test_crossing_vehicle_is_a_stop_line_until_it_has_passed():
    path = np.stack([np.arange(0, 120, 1.0), np.zeros(120)], 1)
    cross = np.stack([np.full(T, 40.0), -20 + 8 * TT], 1)[None]       # north-bound across x = 40
    bodies, heads = _bodies(cross, [np.pi / 2])
    c = blocker_ceilings(path, 0.0, bodies.corners, heads, np.full((1, T), 8.0), 0.9, 1.6, LIM)[0]
    on = np.isfinite(c)
    # on the path only while it crosses it (the walk takes the smallest ceiling from each step on,
    # so it is a stop line until then), and always before x = 40
    assert not on[0] and on.any() and not on[-1]
    assert c[on].max() < 40.0 - 1.0


def test_follower_behind_a_slower_leader_follows_and_verifies():
    model = FootprintModel()
    lead = np.stack([20 + 5 * TT, np.zeros(T)], 1)
    follower_sample = np.stack([0 + 12 * TT, np.zeros(T)], 1)          # would run into the leader
    path = np.stack([np.arange(0, 120, 1.0), np.zeros(120)], 1)
    heading0 = np.zeros(2)
    res = resolve(np.stack([lead, follower_sample]), np.array([True, True]), [path, path],
                  np.array([5.0, 12.0]), np.full(2, 13.89), heading0, np.full(2, 5.0), np.full(2, 1.8),
                  np.array([0, 1]), model, DT, FallbackProfiles(), ref_paths=[path, path], follow=LIM)
    assert res.source.tolist() == [SOURCE_SAMPLE, SOURCE_FOLLOW]
    assert verify(res.xy, heading0, np.full(2, 5.0), np.full(2, 1.8), model) == 0
    v = np.hypot(*np.diff(res.xy[1], axis=0).T) / DT
    assert v[-1] > 3.0                    # it keeps following instead of stopping
    assert (-np.diff(np.concatenate([[12.0], v])) / DT).max() <= LIM.max_decel_mps2 + 1e-6


def _envelope_one_by_one(path, s0, lim):
    """The envelope as the walk computed it per path before the batch (np.convolve, np.cumsum)."""
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    d = np.diff(path, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    seg = np.maximum(np.diff(cum), 1e-6)
    kappa = np.zeros(len(path))
    k = np.abs(np.diff(heading)) / (0.5 * (seg[1:] + seg[:-1]))
    kappa[1:-1] = np.convolve(k, np.ones(3) / 3, mode="same")
    cap = np.sqrt(lim.lateral_accel_mps2 / np.maximum(kappa, 1e-9))
    for i in range(len(cap) - 2, -1, -1):
        cap[i] = min(cap[i], np.sqrt(cap[i + 1] ** 2 + 2 * lim.curve_decel_mps2 * (cum[i + 1] - cum[i])))
    return cum - s0, cap


def _turn(radius_m, n, rng):
    """A 1 m polyline: straight, a quarter turn of ``radius_m``, straight, with cm of jitter."""
    a = np.linspace(0.0, np.pi / 2, max(int(radius_m * np.pi / 2), 2))
    arc = np.stack([20.0 + radius_m * np.sin(a), radius_m * (1 - np.cos(a))], 1)
    pts = np.concatenate([np.stack([np.arange(0.0, 20.0), np.zeros(20)], 1), arc,
                          arc[-1] + np.stack([np.zeros(60), np.arange(1.0, 61.0)], 1)])[:n]
    return pts + rng.normal(0.0, 0.01, pts.shape)


def test_curve_speed_envelope_caps_the_turn_and_brakes_before_it():
    rng = np.random.default_rng(0)
    path = _turn(15.0, 100, rng)
    s, v = curve_speed_envelope(path, 5.0, LIM)
    assert s[0] == -5.0 and s[-1] == pytest.approx(arc_lengths(path)[-1] - 5.0)
    in_turn = (s > 20.0) & (s < 35.0)
    # sqrt(a_lat R) in the turn (about 7.7 m/s at 15 m), braking at curve_decel before it
    assert np.median(v[in_turn]) == pytest.approx(np.sqrt(LIM.lateral_accel_mps2 * 15.0), rel=0.15)
    assert v[0] > v[in_turn].max()
    assert (v[:-1] <= np.sqrt(v[1:] ** 2 + 2 * LIM.curve_decel_mps2 * np.diff(s)) + 1e-12).all()


def test_curve_speed_envelopes_are_each_paths_own_to_the_bit():
    """The batch (paths of one length together, any order of lengths) gives each path the values
    of the one-by-one code it replaced, bit for bit (the walk's plans do not change)."""
    rng = np.random.default_rng(3)
    sizes = [(8.0, 100), (25.0, 121), (12.0, 121), (40.0, 7), (6.0, 121), (9.0, 3)]
    paths = [_turn(r, n, rng) for r, n in sizes]
    got = curve_speed_envelopes(paths, LIM)
    assert len(got) == len(paths)
    for path, (cum, cap) in zip(paths, got, strict=True):
        ref_s, ref_v = _envelope_one_by_one(path, 0.0, LIM) if len(path) > 4 else (None, None)
        if ref_s is not None:      # np.convolve's "same" is longer than the path below 5 vertices
            assert np.array_equal(cum, ref_s) and np.array_equal(cap, ref_v)
        s, v = curve_speed_envelope(path, 2.0, LIM)
        assert np.array_equal(s, cum - 2.0) and np.array_equal(v, cap)
    assert got[5][1].shape == (3,) and np.isfinite(got[5][1]).all()


def test_curve_speed_envelopes_name_a_bad_path():
    with pytest.raises(ValueError, match="polylines"):
        curve_speed_envelopes([np.zeros((5, 3))], LIM)


def test_bad_follow_limits():
    with pytest.raises(ValueError, match="max_decel"):
        FollowLimits(max_decel_mps2=9.5)
    with pytest.raises(ValueError, match="buffer"):
        FollowLimits(buffer_m=-1.0)
