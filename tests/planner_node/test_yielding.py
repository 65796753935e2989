"""Car-following profiles of yielding vehicles (planner_node.yielding) and their use in the fallback."""

import numpy as np
import pytest

from planner_node.conflicts import FootprintModel, body_disks, trajectory_headings
from planner_node.fallback import SOURCE_FOLLOW, SOURCE_SAMPLE, FallbackProfiles, resolve, verify
from planner_node.yielding import (
    FollowLimits,
    arc_lengths,
    blocker_ceilings,
    effective_ceiling,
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
    c = effective_ceiling(blocker_ceilings(path, 0.0, bodies.corners, heads, np.full((1, T), 8.0), 0.9, 1.6,
                                           LIM))
    on = np.isfinite(c)
    assert on[0] and not on[-1]                  # bounded first, free once it has crossed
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


def test_bad_follow_limits():
    with pytest.raises(ValueError, match="max_decel"):
        FollowLimits(max_decel_mps2=9.5)
    with pytest.raises(ValueError, match="buffer"):
        FollowLimits(buffer_m=-1.0)


def test_box_rule_waits_at_the_stop_line_instead_of_inside_the_junction():
    """Junction from 20 m to 40 m along the path; a crossing vehicle of higher priority blocks x = 30
    for the whole horizon. Following it alone would creep into the junction and wait at ~27 m."""
    model = FootprintModel()
    path = np.stack([np.arange(0, 120, 1.0), np.zeros(120)], 1)
    cross = np.stack([np.full(T, 32.0), -3 + 0.5 * TT], 1)          # creeping across the path at x = 32
    sample = np.stack([10 * TT, np.zeros(T)], 1)
    heading0 = np.array([np.pi / 2, 0.0])
    common = (np.array([True, True]), [path, path], np.array([0.5, 10.0]), np.full(2, 13.89), heading0,
              np.full(2, 5.0), np.full(2, 1.8), np.array([0, 1]), model, DT, FallbackProfiles())
    free = resolve(np.stack([cross, sample]), *common, ref_paths=[path, path], follow=LIM)
    boxed = resolve(np.stack([cross, sample]), *common, ref_paths=[path, path], follow=LIM,
                    entry_m=np.array([-1.0, 20.0]), exit_m=np.array([5.0, 40.0]))
    assert free.source[1] == SOURCE_FOLLOW and free.xy[1, -1, 0] > 20.0      # waits inside the box
    assert boxed.source[1] == SOURCE_FOLLOW
    assert boxed.xy[1, :, 0].max() <= 20.0 - 0.5 + 1e-6                       # waits at the stop line
    assert verify(boxed.xy, heading0, np.full(2, 5.0), np.full(2, 1.8), model) == 0
