"""The conflict kernels against plain references: brute force over all pairs and steps with the
numpy rectangle gap, and a straightforward Python tractrix."""

import math

import numpy as np
import pytest

from planner_node.coordination import conflict_kernels
from planner_node.coordination.conflicts import (
    FootprintModel,
    body_disks,
    conflicts_against,
    detect_conflicts,
    rect_gap,
    trajectory_headings,
)
from tests.planner_node.planner_doubles import queued_bodies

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
                (d < model.floor_m) & (d < d[0] - conflict_kernels.SHRINK_ROUNDING_M))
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


def test_conflicts_against_boxes_on_selected_rows_is_the_same_columns():
    from planner_node.coordination.conflicts import chunk_boxes, conflicts_against_boxes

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


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_standing_vehicles_conflict_exactly_as_brute_force(seed):
    """The kernels skip a step whose bodies are those of the step checked before it, and stop at
    a bound once it can no longer be a conflict: neither changes a decision or a step."""
    model = FootprintModel()
    a, b = queued_bodies(seed), queued_bodies(seed + 50)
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


def test_a_pair_that_starts_overlapping_never_conflicts_like_brute_force():
    """A pair with no gap at the start (d0 = 0: no threshold above 0 is left) is never a conflict;
    the other pairs of the same bodies still are, as brute force finds them."""
    model = FootprintModel()
    a = queued_bodies(31, n_lanes=2, per_lane=4)
    drift = np.array([0.0, 0.4])                      # b: a's bodies drifting sideways after the start
    b = type(a)(a.centers.copy(), a.radius, a.corners.copy())
    b.centers[:, 1:] += drift
    b.corners[:, 1:] += drift
    want, _ = _brute(a, b, model)
    got = conflicts_against(a, b, model)
    own = np.arange(a.n)                              # b's copy of a's own vehicle overlaps it at h = 0
    assert not got[own, own].any() and got.sum() > 3
    np.testing.assert_array_equal(got, want)
