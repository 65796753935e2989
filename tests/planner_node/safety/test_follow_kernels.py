"""The car-following kernels against plain references: the profile, the blockers' ceilings, the
walk's car-following step, and numpy's unwrap."""

import math

import numpy as np
import pytest

from planner_node.coordination.conflicts import FootprintModel, body_disks, trajectory_headings
from planner_node.intake.paths import points_along
from planner_node.numba_cache import f64
from planner_node.safety import follow_kernels
from planner_node.safety.yielding import (
    FollowLimits,
    arc_lengths,
    blocker_ceilings,
    curve_speed_envelope,
    follow_profile,
    project,
)
from tests.planner_node.planner_doubles import queued_bodies

T = 64
TT = np.arange(T) * 0.1


def _follow_reference(v0, v_lim, ceiling, dt, lim: FollowLimits, env_s, env_v):
    a, b, b_max = lim.accel_mps2, lim.decel_mps2, lim.max_decel_mps2
    v, s, out = v0, 0.0, [0.0]
    for k in range(len(ceiling) - 1):
        g = ceiling[k + 1] - s - v * dt / 2 - b * dt * dt / 8
        v_safe = -b * dt / 2 + math.sqrt((b * dt / 2) ** 2 + 2 * b * g) if g > 0 else 0.0
        cap = float(np.interp(s + v * dt, env_s, env_v))
        v_n = max(min(v + a * dt, v_lim, v_safe, max(cap, v - b * dt)), v - b_max * dt, 0.0)
        s += (v + v_n) * dt / 2
        v = v_n
        out.append(s)
    return np.array(out)


def test_follow_profile_matches_the_python_reference():
    lim = FollowLimits()
    ceiling = np.full(T, 40.0)                         # a standing blocker 40 m ahead
    env_s = np.linspace(-2.0, 120.0, 123)
    env_v = np.where((env_s > 50) & (env_s < 70), 6.0, 30.0)
    got = follow_profile(8.0, 13.9, None, ceiling, 0.1, lim, (env_s, env_v))
    np.testing.assert_allclose(got, _follow_reference(8.0, 13.9, ceiling, 0.1, lim, env_s, env_v), atol=1e-9)
    assert got[-1] <= 40.0 and np.all(np.diff(got) >= 0)


def _ceilings_reference(path, s_start, corners, heads, speeds, half_width, gap, lim):
    """``blocker_ceilings`` in numpy, projecting every corner on every vertex of the coarse path."""
    coarse = path[::2] if len(path) > 4 else path
    s, lat, tan = project(coarse, arc_lengths(coarse), corners)
    masked = np.where((lat <= half_width + gap) & (s >= s_start - 0.5), s, np.inf)
    k = masked.argmin(axis=2)
    s_min = np.take_along_axis(masked, k[..., None], axis=2)[..., 0]
    t_k = np.take_along_axis(tan, k[..., None, None], axis=2)[:, :, 0]
    cos = t_k[..., 0] * np.cos(heads) + t_k[..., 1] * np.sin(heads)
    along = np.where(cos >= lim.aligned_cos, np.maximum(speeds, 0.0) * cos, 0.0)
    return s_min - s_start - gap - lim.buffer_m + along ** 2 / (2 * lim.decel_mps2)


def test_blocker_ceilings_match_the_numpy_reference():
    lim = FollowLimits()
    theta = np.linspace(0, np.pi / 2, 80)
    path = np.stack([40 * np.cos(theta), 40 * np.sin(theta)], axis=1)
    rng = np.random.default_rng(5)
    fronts = path[rng.integers(10, 70, (3, T))] + rng.normal(0, 1.5, (3, T, 2))
    fronts[1, ::3] += 60.0       # far from the path (and its bounding box) at every third step
    heads = rng.uniform(-np.pi, np.pi, (3, T))
    bodies = body_disks(fronts, heads, np.full(3, 5.0), np.full(3, 1.8))
    speeds = rng.uniform(-1, 12, (3, T))
    got = blocker_ceilings(path, 3.0, bodies.corners, heads, speeds, 0.9, 1.6, lim)
    want = _ceilings_reference(path, 3.0, bodies.corners, heads, speeds, 0.9, 1.6, lim)
    assert np.isfinite(want).sum() > 20 and np.isinf(want).sum() > 0
    np.testing.assert_allclose(got, want, atol=1e-9)


def test_add_blockers_folds_the_blockers_ceilings_into_the_floor_like_numpy():
    lim = FollowLimits()
    theta = np.linspace(0, np.pi / 2, 80)
    path = np.stack([40 * np.cos(theta), 40 * np.sin(theta)], axis=1)
    rng = np.random.default_rng(8)
    fronts = path[np.sort(rng.integers(10, 70, (5, T)), axis=1)] + rng.normal(0, 0.3, (5, T, 2))
    heads = rng.uniform(-np.pi, np.pi, (5, T))
    bodies = body_disks(fronts, heads, np.full(5, 5.0), np.full(5, 1.8))
    rows_a, rows_b = np.array([3, 0]), np.array([4])
    floor = np.full(T, np.inf)
    floor[40:] = 30.0                          # a stop line from step 40 on
    want_floor = floor.copy()
    corners = bodies.corners[np.concatenate([rows_a, rows_b])]
    front = 0.5 * (corners[:, :, 0] + corners[:, :, 1])
    axis = corners[:, :, 0] - corners[:, :, 3]
    b_heads = np.arctan2(axis[..., 1], axis[..., 0])
    speeds = np.hypot(*np.diff(front, axis=1).transpose(2, 0, 1)) / 0.1
    speeds = np.concatenate([speeds[:, :1], speeds], axis=1)
    ceil = blocker_ceilings(path, 3.0, corners, b_heads, speeds, 0.9, 1.6, lim)
    want_floor = np.minimum(want_floor, ceil.min(axis=0))
    coarse = f64(path[::2])
    got = follow_kernels.add_blockers(coarse, f64(arc_lengths(coarse)), 3.0, bodies.corners, rows_a,
                               bodies.corners, rows_b, 0.1, 0.9 + 1.6, lim.aligned_cos, 1.6, lim.buffer_m,
                               lim.decel_mps2, floor)
    assert np.isfinite(ceil).sum() > 50
    np.testing.assert_allclose(floor, want_floor, atol=1e-9)       # updated in place
    # the future bounds the present: the smallest of the floor from each step on
    np.testing.assert_allclose(got, np.minimum.accumulate(want_floor[::-1])[::-1], atol=1e-9)


def _walk_follow_reference(path, s0, start, v0, v_lim, hold, length, width, h0, committed, k, soft,
                           s_rows, model, lim, dt, rounds):
    """The walk's car-following loop as numpy-level calls (``try_follow`` before
    ``follow_kernels.follow_behind`` fused it): (clear, xy, corners)."""
    from planner_node.coordination.conflicts import TRAIL_FRACTION, chunk_boxes, conflicts_against_boxes

    env = curve_speed_envelope(path, s0, lim)
    coarse = path[::2]
    floor = np.full(T, hold)
    ceiling = floor.copy()
    blockers = np.zeros(k, dtype=bool)
    soft_seen = np.zeros(soft[0].n, dtype=bool)
    for _ in range(rounds):
        s_rel = follow_profile(v0, v_lim, None, ceiling, dt, lim, env)
        xy = points_along(path, s0 + s_rel)
        xy += start - xy[0]
        body = body_disks(xy[None], trajectory_headings(xy[None], np.array([h0]), np.array([length])),
                          np.array([length]), np.array([width]), model.disks_per_vehicle)
        assert np.isclose(TRAIL_FRACTION * length, 0.6 * length)
        boxes = chunk_boxes(body, model)
        hit = conflicts_against_boxes(body, boxes, committed[0], committed[1], model,
                                      rows=np.arange(k))[0]
        s_hit = s_rows[conflicts_against_boxes(body, boxes, soft[0], soft[1], model, rows=s_rows)[0]]
        if not hit.any() and s_hit.size == 0:
            return True, xy, body.corners[0]
        new = hit & ~blockers
        s_new = s_hit[~soft_seen[s_hit]]
        if not new.any() and s_new.size == 0:
            break
        blockers |= new
        soft_seen[s_new] = True
        ceiling = follow_kernels.add_blockers(coarse, f64(arc_lengths(coarse)), s0, committed[0].corners,
                                       np.nonzero(new)[0], soft[0].corners, s_new, dt,
                                       width / 2 + model.gap_m, lim.aligned_cos, model.gap_m, lim.buffer_m,
                                       lim.decel_mps2, floor)
    return False, xy, body.corners[0]


@pytest.mark.parametrize("case", ["leader", "crossing", "hold", "blocked"])
def test_follow_behind_is_the_walks_car_following_loop(case):
    """``follow_kernels.follow_behind`` against the loop it fused: behind a slow leader, behind a crossing
    vehicle and a standing one not committed yet, at a hold line, and blocked for good (a vehicle
    standing right in front)."""
    from planner_node.coordination.conflicts import chunk_boxes

    model, lim, dt = FootprintModel(), FollowLimits(), 0.1
    theta = np.linspace(0.0, np.pi / 2, 40)
    bend = np.stack([60 + 25 * np.sin(theta), 25 * (1 - np.cos(theta))], -1)
    path = np.concatenate([np.stack([np.arange(0.0, 60.0), np.zeros(60)], -1), bend])
    length, width, s0, v0 = 4.8, 1.8, 2.0, 8.0
    start = points_along(path, np.array([s0]))[0]

    def along(s_start, v):
        return points_along(path, s_start + v * TT)

    rows = [along(20.0, 3.0),                                               # a slow leader
            np.stack([np.full(T, 45.0), -30.0 + 9.0 * TT], -1),             # crossing at x = 45
            np.stack([np.full(T, -50.0), np.zeros(T)], -1)]                 # far away, standing
    if case == "blocked":
        rows[0] = along(s0 + length + 0.5, 0.0)
    xy = np.stack(rows)
    heads = np.array([0.0, np.pi / 2, 0.0])
    committed_b = body_disks(xy, trajectory_headings(xy, heads, np.full(3, 4.8)), np.full(3, 4.8),
                             np.full(3, 1.8), model.disks_per_vehicle)
    soft_xy = along(52.0, 0.0)[None]
    soft_b = body_disks(soft_xy, trajectory_headings(soft_xy, np.zeros(1), np.full(1, 4.8)),
                        np.full(1, 4.8), np.full(1, 1.8), model.disks_per_vehicle)
    c_lo, c_hi = chunk_boxes(committed_b, model)
    s_lo, s_hi = chunk_boxes(soft_b, model)
    k = 1 if case in ("leader", "hold", "blocked") else 3
    hold = 30.0 if case == "hold" else np.inf
    s_rows = np.array([0], dtype=np.int64) if case == "crossing" else np.zeros(0, dtype=np.int64)
    want = _walk_follow_reference(path, s0, start, v0, 13.9, hold, length, width, 0.0,
                                  (committed_b, (c_lo, c_hi)), k, (soft_b, (s_lo, s_hi)), s_rows, model,
                                  lim, dt, 5)

    f = f64
    env_s, env_v = curve_speed_envelope(path, s0, lim)
    coarse = f(path[::2])
    got = follow_kernels.follow_behind(
        f(path), s0, coarse, f(arc_lengths(coarse)), f(env_s), f(env_v), v0, 13.9,
        hold, float(start[0]), float(start[1]), length, dt, lim.accel_mps2, lim.decel_mps2,
        lim.max_decel_mps2, width / 2 + model.gap_m, lim.aligned_cos, lim.buffer_m, 0.0, 0.6 * length, width,
        model.disks_per_vehicle, model.gap_m / 2, model.chunk_steps,
        committed_b.centers, committed_b.radius, committed_b.corners, c_lo, c_hi,
        c_lo.min(axis=1), c_hi.max(axis=1), k, soft_b.centers, soft_b.radius, soft_b.corners, s_lo, s_hi,
        s_lo.min(axis=1), s_hi.max(axis=1), s_rows, model.gap_m, model.clearance_m, model.tolerance_m, 5)
    assert got[0] == want[0] == (case != "blocked")
    np.testing.assert_array_equal(got[1], want[1])
    np.testing.assert_array_equal(got[4][0], want[2])
    progress = np.hypot(*(got[1][-1] - got[1][0]))
    free = {"leader": 45.0, "crossing": 40.0, "hold": 30.0,
            "blocked": v0 ** 2 / (2 * lim.max_decel_mps2) + v0 * dt}       # braking hard, in vain
    assert progress < free[case] + 1e-6           # each case is held back by what it is about


def test_blocker_ceilings_on_a_path_with_a_long_segment():
    """Corners beside the middle of a 40 m segment (the case that bounds the vertex search of
    ``follow_kernels.blocker_ceilings``) against the projection over every vertex."""
    lim = FollowLimits()
    path = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0], [84.0, 0.0], [86.0, 0.0], [88.0, 1.0]])
    rng = np.random.default_rng(3)
    fronts = np.stack([rng.uniform(-5, 95, (2, T)), rng.uniform(-9, 9, (2, T))], -1)
    heads = rng.uniform(-np.pi, np.pi, (2, T))
    bodies = body_disks(fronts, heads, np.full(2, 5.0), np.full(2, 1.8))
    speeds = rng.uniform(0, 12, (2, T))
    got = blocker_ceilings(path, 1.0, bodies.corners, heads, speeds, 0.9, 1.6, lim)
    want = _ceilings_reference(path, 1.0, bodies.corners, heads, speeds, 0.9, 1.6, lim)
    assert np.isfinite(want).sum() > 20 and np.isinf(want).sum() > 20
    np.testing.assert_array_equal(got, want)


def test_blocker_ceilings_of_standing_blockers_match_the_numpy_reference():
    lim = FollowLimits()
    path = np.stack([np.linspace(-60, 40, 101), np.zeros(101)], axis=1)
    bodies = queued_bodies(21, n_lanes=1, per_lane=5)
    heads = np.zeros((5, T))
    speeds = np.vstack([np.zeros((1, T)), np.abs(np.diff(bodies.corners[1:, :, 0, 0], axis=1,
                                                         prepend=bodies.corners[1:, :1, 0, 0])) / 0.1])
    got = blocker_ceilings(path, 0.0, bodies.corners, heads, speeds, 0.9, 1.6, lim)
    want = _ceilings_reference(path, 0.0, bodies.corners, heads, speeds, 0.9, 1.6, lim)
    assert np.isfinite(want).all()
    np.testing.assert_array_equal(got, want)


def test_unwrap_rows_is_numpys_unwrap_to_the_bit():
    """Random walks of angles, steps of exactly +-pi (numpy's boundary rule), one-point and empty
    rows; with NaN or inf the same finite values and the same non-finite places."""
    rng = np.random.default_rng(5)
    for trial in range(60):
        k_n, n = int(rng.integers(1, 12)), int(rng.integers(0, 120))
        p = np.cumsum(rng.normal(size=(k_n, n)) * rng.choice([0.1, 1.0, 3.0, 10.0]), axis=1)
        if trial % 3 == 0 and n > 3:
            p[:, 2] = p[:, 1] + math.pi
            p[:, 3] = p[:, 2] - math.pi
        want = np.unwrap(p, axis=-1)
        assert follow_kernels.unwrap_rows(p).tobytes() == want.tobytes()
    p = np.cumsum(rng.normal(size=(3, 30)), axis=1)
    p[0, 4], p[1, 7] = np.nan, np.inf
    with np.errstate(invalid="ignore"):
        want = np.unwrap(p, axis=-1)
    got = follow_kernels.unwrap_rows(p)
    finite = np.isfinite(want)
    assert np.array_equal(np.isfinite(got), finite) and got[finite].tobytes() == want[finite].tobytes()
