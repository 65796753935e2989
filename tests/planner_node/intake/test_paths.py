"""The lane paths' geometry kernels against numpy: points along, projections, arc lengths, the
points of a vehicle's path that path confirmation takes."""

import math

import numpy as np
import pytest

from planner_node.intake import paths
from planner_node.intake.paths import points_along, points_along_each
from planner_node.safety.yielding import arc_lengths, project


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


def test_project_polyline_is_the_numpy_projection_over_every_segment():
    from planner_node.intake.confirmation import project as confirm_project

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
    from planner_node.intake.confirmation import _cum, at_arc_length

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
    """``paths.chain_task_points`` against the calls ``confirm`` made before: ``project`` of the
    position and ``at_arc_length`` at s0 + offsets with the first point replaced, to the bit."""
    from planner_node.intake.confirmation import _cum, at_arc_length, project

    rng = np.random.default_rng(17)
    offsets = np.arange(0.0, 120.0 + 1e-9, 1.0)
    for trial in range(300):
        path = np.cumsum(rng.normal(size=(int(rng.integers(2, 60)), 2)) * 3, axis=0)
        if trial % 5 == 0 and len(path) > 6:
            path[3:5] = path[3]                  # a zero-length segment
        cum = _cum(path)
        x, y = (float(v) for v in path[int(rng.integers(len(path)))] + rng.normal(size=2))
        s0, ahead = paths.chain_task_points(path, cum, x, y, offsets)
        want_s0, _ = project(path, np.array([x, y]))
        want_ahead = at_arc_length(path, cum, want_s0 + offsets)
        want_ahead[0] = [x, y]
        assert s0 == want_s0
        assert ahead.tobytes() == want_ahead.tobytes()


def test_points_along_holds_geometry():
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    pts = points_along(path, np.array([0.0, 5.0, 15.0, 25.0]))
    assert np.allclose(pts, [[0, 0], [5, 0], [10, 5], [10, 15]])


def test_points_along_each_is_points_along_row_by_row():
    rng = np.random.default_rng(4)
    paths = [np.cumsum(rng.normal(size=(k, 2)), axis=0) for k in (2, 7, 30)]
    paths.append(np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]]))     # all one point: held there
    paths.append(np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 4.0]]))     # a zero-length segment skipped
    s = rng.uniform(-2.0, 40.0, size=(len(paths), 9))
    got = points_along_each(paths, s)
    assert got.shape == (len(paths), 9, 2)
    for r, path in enumerate(paths):
        assert np.array_equal(got[r], points_along(path, s[r]))
    assert points_along_each([], np.zeros((0, 4))).shape == (0, 4, 2)
    with pytest.raises(ValueError, match="one row"):
        points_along_each(paths[:2], s)
    with pytest.raises(ValueError, match="at least one point"):
        points_along_each([paths[0], np.zeros((0, 2))], s[:2])
