"""The compiled kernels against plain references: brute force over all pairs and steps with the
numpy rectangle gap, and straightforward Python or numpy versions of the path helpers."""

import math

import numpy as np
import pytest

from planner_node import kernels
from planner_node.conflicts import (
    FootprintModel,
    body_disks,
    conflicts_against,
    detect_conflicts,
    rect_gap,
    trajectory_headings,
)
from planner_node.fallback import points_along
from planner_node.yielding import (
    FollowLimits,
    arc_lengths,
    blocker_ceilings,
    curve_speed_envelope,
    follow_profile,
    project,
)

T = 64
TT = np.arange(T) * 0.1


def _traffic(seed: int, n: int, spread_m: float):
    """Straight-line vehicles in a small square: many near misses, some pairs already close at h = 0."""
    rng = np.random.default_rng(seed)
    start = rng.uniform(-spread_m, spread_m, (n, 2))
    hd = rng.uniform(-np.pi, np.pi, n)
    v = rng.uniform(0, 13, n)
    unit = np.stack([np.cos(hd), np.sin(hd)], -1)[:, None]
    xy = start[:, None] + (v[:, None, None] * TT[None, :, None]) * unit
    length, width = rng.uniform(4.0, 6.0, n), rng.uniform(1.6, 2.0, n)
    return body_disks(xy, trajectory_headings(xy, hd, length), length, width)


def _brute(a, b, model: FootprintModel) -> tuple[np.ndarray, np.ndarray]:
    """(conflict matrix, first conflicting step or -1) from the exact gap at every step."""
    mat = np.zeros((a.n, b.n), dtype=bool)
    first = np.full((a.n, b.n), -1)
    for i in range(a.n):
        for j in range(b.n):
            d = rect_gap(a.corners[i], b.corners[j])
            closer = (d < d[0] - model.tolerance_m) | (
                (d < model.floor_m) & (d < d[0] - kernels.SHRINK_ROUNDING_M))
            bad = (d < model.gap_m) & closer
            bad[0] = False
            if bad.any():
                mat[i, j] = True
                first[i, j] = int(np.argmax(bad))
    return mat, first


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_conflicts_against_matches_brute_force_exactly(seed):
    model = FootprintModel()
    a, b = _traffic(seed, 25, 30.0), _traffic(seed + 100, 30, 30.0)
    want, _ = _brute(a, b, model)
    got = conflicts_against(a, b, model)
    assert want.sum() > 5 and (~want).sum() > 5        # the scene has both kinds
    np.testing.assert_array_equal(got, want)


def test_detect_conflicts_reports_the_first_step_its_gap_and_the_closest_disks():
    model = FootprintModel()
    bodies = _traffic(7, 40, 35.0)
    found = detect_conflicts(bodies, model)
    _, first = _brute(bodies, bodies, model)
    want = {(i, j, int(first[i, j])) for i, j in zip(*np.nonzero(first >= 0), strict=True) if i < j}
    assert found.count == len(want) > 0
    assert set(zip(found.i.tolist(), found.j.tolist(), found.step.tolist(), strict=True)) == want
    assert np.all(np.diff(found.step) >= 0)            # sorted by step
    for k in range(found.count):
        i, j, s = found.i[k], found.j[k], found.step[k]
        exact = float(rect_gap(bodies.corners[i, s], bodies.corners[j, s]))
        assert found.distance_m[k] == pytest.approx(exact, abs=1e-9)
        d = np.hypot(*(bodies.centers[i, s][:, None] - bodies.centers[j, s][None]).transpose(2, 0, 1))
        assert np.hypot(*(found.center_i[k] - found.center_j[k])) == pytest.approx(d.min())


def test_detect_conflicts_honours_the_pair_mask_and_rejects_a_wrong_shape():
    model = FootprintModel()
    bodies = _traffic(7, 40, 35.0)
    everything = detect_conflicts(bodies, model)
    mask = np.ones((40, 40), dtype=bool)
    mask[everything.i[0], everything.j[0]] = False
    masked = detect_conflicts(bodies, model, pair_mask=mask)
    assert masked.count == everything.count - 1
    with pytest.raises(ValueError, match="pair_mask has shape"):
        detect_conflicts(bodies, model, pair_mask=np.ones((3, 3), dtype=bool))


def _tractrix_reference(xy, h0, trail):
    out = [h0]
    rx, ry = xy[0, 0] - trail * math.cos(h0), xy[0, 1] - trail * math.sin(h0)
    h = h0
    for px, py in xy[1:]:
        if (px - rx) ** 2 + (py - ry) ** 2 > 1e-18:
            h = math.atan2(py - ry, px - rx)
        rx, ry = px - trail * math.cos(h), py - trail * math.sin(h)
        out.append(h)
    return np.array(out)


def test_tractrix_matches_the_python_reference_and_takes_read_only_inputs():
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(0.0, 0.5, (5, T, 2)), axis=1)
    xy[2, 10:20] = xy[2, 10]                           # standing still keeps the heading
    h0 = rng.uniform(-3, 3, 5)
    length = rng.uniform(4, 6, 5)
    xy.flags.writeable = False
    got = trajectory_headings(xy, h0, length)
    for i in range(5):
        np.testing.assert_allclose(got[i], _tractrix_reference(xy[i], h0[i], 0.6 * length[i]), atol=1e-12)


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


def test_points_along_and_projections_match_numpy_references():
    theta = np.linspace(0, np.pi / 2, 60)
    path = np.stack([30 * np.cos(theta), 30 * np.sin(theta)], axis=1)
    cum = arc_lengths(path)
    s = np.array([[-1.0, 0.0, 5.5], [20.0, cum[-1], cum[-1] + 3.0]])
    got = points_along(path, s)
    # a repeated vertex changes nothing
    np.testing.assert_allclose(points_along(np.insert(path, 10, path[10], axis=0), s), got, atol=1e-12)
    assert got.shape == (2, 3, 2)
    ref = np.stack([np.interp(np.clip(s, 0, cum[-1]), cum, path[:, k]) for k in range(2)], axis=-1)
    np.testing.assert_allclose(got[s <= cum[-1]], ref[s <= cum[-1]], atol=1e-9)
    d_end = path[-1] - path[-2]
    np.testing.assert_allclose(got[1, 2], path[-1] + 3.0 * d_end / np.hypot(*d_end), atol=1e-9)   # straight
    pts = path[5:50:7] + np.array([0.8, -0.3])
    s_got, lat, tan = project(path, cum, pts)
    seg_a, seg_d = path[:-1], np.diff(path, axis=0)
    for p, sg, la, tg in zip(pts, s_got, lat, tan, strict=True):
        u = np.clip(((p - seg_a) * seg_d).sum(-1) / np.maximum((seg_d ** 2).sum(-1), 1e-12), 0, 1)
        e = np.hypot(*(p - seg_a - u[:, None] * seg_d).T)
        k = int(np.argmin(e))
        assert la == pytest.approx(e[k], abs=1e-9)
        assert sg == pytest.approx(cum[k] + u[k] * np.hypot(*seg_d[k]), abs=1e-9)
        assert np.hypot(*tg) == pytest.approx(1.0)


def test_nearest_vertex_distance_is_the_brute_force_minimum():
    rng = np.random.default_rng(3)
    paths = rng.uniform(0, 50, (3, 40, 2))
    xy = rng.uniform(0, 50, (3, 10, 2))
    want = np.sqrt(((xy[:, :, None] - paths[:, None]) ** 2).sum(-1).min(-1))
    np.testing.assert_allclose(kernels.nearest_vertex_distance(xy, paths), want, atol=1e-12)


def test_f64_gives_writable_contiguous_float64_without_copying_one():
    a = np.zeros((3, 4))
    assert kernels.f64(a) is a
    ro = np.broadcast_to(np.arange(3), (2, 3))
    out = kernels.f64(ro[:, ::2])
    assert out.dtype == np.float64 and out.flags.c_contiguous and out.flags.writeable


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


def test_conflicts_against_boxes_on_selected_rows_is_the_same_columns():
    from planner_node.conflicts import chunk_boxes, conflicts_against_boxes

    model = FootprintModel()
    a, b = _traffic(4, 10, 30.0), _traffic(104, 30, 30.0)
    a_boxes, b_boxes = chunk_boxes(a, model), chunk_boxes(b, model)
    full = conflicts_against_boxes(a, a_boxes, b, b_boxes, model)
    rows = np.array([29, 3, 3, 17, 0])
    got = conflicts_against_boxes(a, a_boxes, b, b_boxes, model, rows=rows)
    assert full.any()
    np.testing.assert_array_equal(got, full[:, rows])
    with pytest.raises(ValueError, match="rows must index the 30 others"):
        conflicts_against_boxes(a, a_boxes, b, b_boxes, model, rows=np.array([30]))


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
    coarse = kernels.f64(path[::2])
    got = kernels.add_blockers(coarse, kernels.f64(arc_lengths(coarse)), 3.0, bodies.corners, rows_a,
                               bodies.corners, rows_b, 0.1, 0.9 + 1.6, lim.aligned_cos, 1.6, lim.buffer_m,
                               lim.decel_mps2, floor)
    assert np.isfinite(ceil).sum() > 50
    np.testing.assert_allclose(floor, want_floor, atol=1e-9)       # updated in place
    # the future bounds the present: the smallest of the floor from each step on
    np.testing.assert_allclose(got, np.minimum.accumulate(want_floor[::-1])[::-1], atol=1e-9)


def test_project_polyline_is_the_numpy_projection_over_every_segment():
    from planner_node.confirmation import project as confirm_project

    def reference(path, xy):
        a, d = path[:-1], np.diff(path, axis=0)
        l2 = np.maximum((d * d).sum(1), 1e-12)
        u = np.clip(((xy - a) * d).sum(1) / l2, 0.0, 1.0)
        dist = np.hypot(*(xy - (a + u[:, None] * d)).T)
        k = int(np.argmin(dist))
        cum = np.concatenate([[0.0], np.cumsum(np.hypot(*d.T))])
        return float(cum[k] + u[k] * math.sqrt(l2[k])), float(dist[k])

    rng = np.random.default_rng(11)
    for trial in range(300):
        path = np.cumsum(rng.normal(size=(int(rng.integers(2, 60)), 2)), axis=0)
        if trial % 5 == 0 and len(path) > 6:
            path[3:5] = path[3]                  # a zero-length segment
        xy = rng.normal(size=2) * 5
        assert confirm_project(path, xy) == reference(path, xy)
    with pytest.raises(ValueError, match="at least 2 points"):
        confirm_project(np.zeros((1, 2)), np.zeros(2))


def test_arc_lengths_are_numpys_cumulative_hypot_to_the_bit():
    rng = np.random.default_rng(13)
    for n in [0, 1, 2, 3, 120, 400]:
        for scale in (1e-3, 1.0, 300.0):
            path = np.cumsum(rng.normal(size=(n, 2)) * scale, axis=0)
            want = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
            assert arc_lengths(path).tobytes() == want.tobytes()
    assert arc_lengths(np.array([[1, 1], [4, 5]])).tolist() == [0.0, 5.0]     # integers: as floats
    with pytest.raises(ValueError, match=r"\(N, 2\) polyline"):
        arc_lengths(np.zeros((4, 3)))


def test_at_arc_length_is_the_numpy_interpolation_to_the_bit():
    from planner_node.confirmation import _cum, at_arc_length

    def reference(path, cum, s):
        idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(path) - 2)
        u = (s - cum[idx]) / np.maximum(cum[idx + 1] - cum[idx], 1e-12)
        return path[idx] + u[..., None] * (path[idx + 1] - path[idx])

    rng = np.random.default_rng(12)
    for trial in range(300):
        path = np.cumsum(rng.normal(size=(int(rng.integers(2, 60)), 2)), axis=0)
        if trial % 5 == 0 and len(path) > 6:
            path[3:5] = path[3]                  # a zero-length segment
        cum = _cum(path)
        s = np.concatenate([rng.uniform(-5.0, cum[-1] + 5.0, 40), cum[:3], [cum[-1]]])  # both ends, vertices
        got = at_arc_length(path, cum, s)
        assert got.tobytes() == reference(path, cum, s).tobytes()
    grid = np.zeros((2, 3))                      # not flat: the numpy path, the same formula
    assert at_arc_length(path, cum, grid).shape == (2, 3, 2)
    assert at_arc_length(path, cum, grid).tobytes() == reference(path, cum, grid).tobytes()


def test_chain_task_points_are_the_projection_and_interpolations_they_replace():
    """``kernels.chain_task_points`` against the calls ``confirm`` made before: ``project`` of the
    position, ``at_arc_length`` at s0 + offsets with the first point replaced, and the goal
    ``min(reach, remaining)`` ahead (0 when the position projects past the end), to the bit."""
    from planner_node.confirmation import _cum, at_arc_length, project

    rng = np.random.default_rng(17)
    offsets = np.arange(0.0, 120.0 + 1e-9, 1.0)
    for trial in range(300):
        path = np.cumsum(rng.normal(size=(int(rng.integers(2, 60)), 2)) * 3, axis=0)
        if trial % 5 == 0 and len(path) > 6:
            path[3:5] = path[3]                  # a zero-length segment
        cum = _cum(path)
        x, y = (float(v) for v in path[int(rng.integers(len(path)))] + rng.normal(size=2))
        reach = float(rng.choice([0.0, rng.uniform(0.0, 90.0), 1e3]))
        s0, ahead, goal = kernels.chain_task_points(path, cum, x, y, offsets, reach)
        want_s0, _ = project(path, np.array([x, y]))
        want_ahead = at_arc_length(path, cum, want_s0 + offsets)
        want_ahead[0] = [x, y]
        want_goal = at_arc_length(path, cum, np.array([want_s0 + min(reach, max(cum[-1] - want_s0, 0.0))]))[0]
        assert s0 == want_s0
        assert ahead.tobytes() == want_ahead.tobytes() and goal.tobytes() == want_goal.tobytes()


def test_continuation_is_the_numpy_follow_then_hardest_stop():
    """``kernels.continuation`` against the numpy composition it replaced in the walk: project
    the step-``kk`` point onto the path, brake from its speed with ``hardest_stop_arcs``, place
    the rest along the path, then headings, bodies and chunk boxes."""
    from planner_node.conflicts import chunk_boxes
    from planner_node.fallback import FallbackProfiles, hardest_decel_mps2, hardest_stop_arcs

    rng = np.random.default_rng(7)
    theta = np.linspace(0.0, np.pi / 2, 60)
    path = np.stack([20 * np.sin(theta), 20 * (1 - np.cos(theta))], -1)      # a 31 m quarter circle
    path = np.concatenate([path, path[-1] + np.arange(1, 30)[:, None] * np.array([0.0, 1.0])])
    cum = arc_lengths(path)
    model, profiles, kk, dt = FootprintModel(), FallbackProfiles(), 4, 0.1
    length, width, h0 = 4.8, 1.8, 0.0
    v0 = rng.uniform(0.0, 14.0, 6)
    v0[0] = 0.0                                      # one row standing
    s = np.cumsum(np.repeat(v0[:, None], T, 1) * dt, axis=1) - v0[:, None] * dt
    xy = points_along(path, s) + rng.normal(0, 0.05, (6, 1, 2))
    centers, radius, corners, lo, hi = kernels.continuation(
        kernels.f64(xy), kk, kernels.f64(path), kernels.f64(cum),
        hardest_decel_mps2(profiles), dt, h0, length * 0.6, length, width,
        model.disks_per_vehicle, model.gap_m / 2, model.chunk_steps)

    out = xy.copy()
    v_re = np.hypot(*(xy[:, kk] - xy[:, kk - 1]).T) / dt
    arcs = hardest_stop_arcs(v_re, T - kk, dt, profiles)
    s_re = project(path, cum, xy[:, kk])[0]
    for r in range(len(xy)):
        pts = points_along(path, s_re[r] + arcs[r])
        out[r, kk:] = pts + (xy[r, kk] - pts[0])
    want = body_disks(out, trajectory_headings(out, np.full(6, h0), np.full(6, length)),
                      np.full(6, length), np.full(6, width), model.disks_per_vehicle)
    want_lo, want_hi = chunk_boxes(want, model)
    for got_a, want_a in ((centers, want.centers), (radius, want.radius), (corners, want.corners),
                          (lo, want_lo), (hi, want_hi)):
        np.testing.assert_allclose(got_a, want_a, rtol=0, atol=1e-9)
    as_given = body_disks(xy, trajectory_headings(xy, np.full(6, h0), np.full(6, length)),
                          np.full(6, length), np.full(6, width), model.disks_per_vehicle)
    np.testing.assert_allclose(corners[:, :kk + 1], as_given.corners[:, :kk + 1], atol=1e-12)
    # the braking part stops: the last two steps' fronts coincide for every row
    front = corners[:, :, :2].mean(axis=2)
    assert np.allclose(front[:, -1], front[:, -2], atol=1e-9)
    assert not np.allclose(front[1:, kk + 1], front[1:, kk])                      # and it moved first


def _walk_follow_reference(path, s0, start, v0, v_lim, hold, length, width, h0, committed, k, soft,
                           s_rows, model, lim, dt, rounds):
    """The walk's car-following loop as numpy-level calls (``try_follow`` before
    ``kernels.follow_behind`` fused it): (clear, xy, corners)."""
    from planner_node.conflicts import TRAIL_FRACTION, chunk_boxes, conflicts_against_boxes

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
        ceiling = kernels.add_blockers(coarse, kernels.f64(arc_lengths(coarse)), s0, committed[0].corners,
                                       np.nonzero(new)[0], soft[0].corners, s_new, dt,
                                       width / 2 + model.gap_m, lim.aligned_cos, model.gap_m, lim.buffer_m,
                                       lim.decel_mps2, floor)
    return False, xy, body.corners[0]


@pytest.mark.parametrize("case", ["leader", "crossing", "hold", "blocked"])
def test_follow_behind_is_the_walks_car_following_loop(case):
    """``kernels.follow_behind`` against the loop it fused: behind a slow leader, behind a crossing
    vehicle and a standing one not committed yet, at a hold line, and blocked for good (a vehicle
    standing right in front)."""
    from planner_node.conflicts import chunk_boxes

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

    f = kernels.f64
    env_s, env_v = curve_speed_envelope(path, s0, lim)
    coarse = f(path[::2])
    got = kernels.follow_behind(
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
    ``kernels.blocker_ceilings``) against the projection over every vertex."""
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


def _queues(seed: int, n_lanes: int = 4, per_lane: int = 6):
    """Queues on parallel lanes 3.2 m apart: bumper gaps of 0.5-3 m, each vehicle standing from
    the start, or creeping then standing from a random step, or braking to a stop (so many steps
    repeat the step before bit for bit, and many pairs start closer than ``gap_m``)."""
    rng = np.random.default_rng(seed)
    xy, heads, lengths, widths = [], [], [], []
    for lane in range(n_lanes):
        x = rng.uniform(-5, 5)
        for _ in range(per_lane):
            length = rng.uniform(4.0, 6.0)
            kind = rng.integers(3)
            if kind == 0:                  # standing all along
                travel = np.zeros(T)
            elif kind == 1:                # creeping, then standing from step k
                k = rng.integers(1, T)
                travel = np.minimum(TT, TT[k]) * rng.uniform(0.2, 2.0)
            else:                          # braking from v to a stop
                v, b = rng.uniform(1, 6), rng.uniform(1, 4)
                tt = np.minimum(TT, v / b)
                travel = v * tt - 0.5 * b * tt * tt
            front = np.stack([x + travel, np.full(T, 3.2 * lane + rng.normal(0, 0.05))], -1)
            xy.append(front)
            heads.append(0.0)
            lengths.append(length)
            widths.append(rng.uniform(1.6, 2.0))
            x -= length + rng.uniform(0.5, 3.0)
    xy, lengths, widths = np.array(xy), np.array(lengths), np.array(widths)
    return body_disks(xy, trajectory_headings(xy, np.array(heads), lengths), lengths, widths)


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_standing_vehicles_conflict_exactly_as_brute_force(seed):
    """The kernels skip a step whose bodies are those of the step checked before it, and stop at
    a bound once it can no longer be a conflict: neither changes a decision or a step."""
    model = FootprintModel()
    a, b = _queues(seed), _queues(seed + 50)
    b = type(b)(b.centers + np.array([1.7, 0.0]), b.radius, b.corners + np.array([1.7, 0.0]))
    standing = (np.diff(a.corners, axis=1) == 0).all(axis=(2, 3)).sum()
    assert standing > 500                          # many steps repeat the one before
    want, _ = _brute(a, b, model)
    assert want.sum() > 5 and (~want).sum() > 5
    np.testing.assert_array_equal(conflicts_against(a, b, model), want)
    found = detect_conflicts(a, model)
    _, first = _brute(a, a, model)
    expect = {(i, j, int(first[i, j])) for i, j in zip(*np.nonzero(first >= 0), strict=True) if i < j}
    assert found.count == len(expect) > 0
    assert set(zip(found.i.tolist(), found.j.tolist(), found.step.tolist(), strict=True)) == expect
    for k in range(found.count):
        exact = float(rect_gap(a.corners[found.i[k], found.step[k]], a.corners[found.j[k], found.step[k]]))
        assert found.distance_m[k] == exact


def test_blocker_ceilings_of_standing_blockers_match_the_numpy_reference():
    lim = FollowLimits()
    path = np.stack([np.linspace(-60, 40, 101), np.zeros(101)], axis=1)
    bodies = _queues(21, n_lanes=1, per_lane=5)
    heads = np.zeros((5, T))
    speeds = np.vstack([np.zeros((1, T)), np.abs(np.diff(bodies.corners[1:, :, 0, 0], axis=1,
                                                         prepend=bodies.corners[1:, :1, 0, 0])) / 0.1])
    got = blocker_ceilings(path, 0.0, bodies.corners, heads, speeds, 0.9, 1.6, lim)
    want = _ceilings_reference(path, 0.0, bodies.corners, heads, speeds, 0.9, 1.6, lim)
    assert np.isfinite(want).all()
    np.testing.assert_array_equal(got, want)


def test_a_pair_that_starts_overlapping_never_conflicts_like_brute_force():
    """A pair with no gap at the start (d0 = 0: no threshold above 0 is left) is never a conflict;
    the other pairs of the same bodies still are, as brute force finds them."""
    model = FootprintModel()
    a = _queues(31, n_lanes=2, per_lane=4)
    drift = np.array([0.0, 0.4])                      # b: a's bodies drifting sideways after the start
    b = type(a)(a.centers.copy(), a.radius, a.corners.copy())
    b.centers[:, 1:] += drift
    b.corners[:, 1:] += drift
    want, _ = _brute(a, b, model)
    got = conflicts_against(a, b, model)
    own = np.arange(a.n)                              # b's copy of a's own vehicle overlaps it at h = 0
    assert not got[own, own].any() and got.sum() > 3
    np.testing.assert_array_equal(got, want)


def test_path_frames_and_end_arcs_are_the_walks_one_by_one_projections_to_the_bit():
    """``fallback.resolve``'s frames of every vehicle in one call: arc lengths, and the start's arc
    length (0 where the path starts exactly there); where samples end along their paths."""
    rng = np.random.default_rng(3)
    n, p = 9, 40
    s = np.arange(p, dtype=float)
    paths = np.stack([np.stack([s * math.cos(a), s * math.sin(a) + 0.02 * s ** 2 * b], axis=1)
                      for a, b in zip(rng.uniform(-3, 3, n), rng.uniform(-1, 1, n), strict=True)])
    starts = paths[:, 0] + rng.normal(0.0, 0.3, (n, 2))
    starts[2] = paths[2, 0]                       # begins exactly at its path
    cums, s0s = kernels.path_frames(paths, starts)
    for v in range(n):
        cum = arc_lengths(paths[v])
        assert cums[v].tobytes() == cum.tobytes()
        want = 0.0 if v == 2 else float(project(paths[v], cum, starts[v][None])[0][0])
        assert s0s[v] == want
    ends = paths[:, 25] + rng.normal(0.0, 0.5, (n, 2))
    rows = np.array([1, 4, 8], dtype=np.int64)
    got = kernels.end_arcs(paths, cums, rows, ends)
    assert got.tolist() == [float(project(paths[v], cums[v], ends[v][None])[0][0]) for v in rows]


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
        assert kernels.unwrap_rows(p).tobytes() == want.tobytes()
    p = np.cumsum(rng.normal(size=(3, 30)), axis=1)
    p[0, 4], p[1, 7] = np.nan, np.inf
    with np.errstate(invalid="ignore"):
        want = np.unwrap(p, axis=-1)
    got = kernels.unwrap_rows(p)
    finite = np.isfinite(want)
    assert np.array_equal(np.isfinite(got), finite) and got[finite].tobytes() == want[finite].tobytes()
