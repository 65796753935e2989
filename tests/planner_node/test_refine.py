import numpy as np
import pytest

from planner_node.refine import project_arc_length, refine

DT = 0.1


def test_refined_sample_is_on_the_path_with_bounded_accelerations_and_keeps_its_progress():
    rng = np.random.default_rng(0)
    path = np.stack([np.arange(0, 130, 2.0), np.zeros(65)], axis=1)[None]
    tt = np.arange(64) * DT
    clean = np.stack([10.0 * tt - 0.5 * tt**2 * 1.0, np.zeros(64)], axis=1)     # slowing at 1 m/s^2
    noisy = clean + rng.normal(0, 0.3, clean.shape)
    noisy[0] = 0.0
    out = refine(noisy[None], path, np.array([10.0]), np.array([13.89]), DT)[0]
    assert np.allclose(out[:, 1], 0.0)                                  # on the centerline
    v = np.diff(out[:, 0]) / DT
    assert (v >= 0).all() and v.max() <= 13.89 + 1e-9
    acc = np.diff(np.concatenate([[10.0], v])) / DT
    assert acc.max() <= 2.6 + 1e-6 and acc.min() >= -4.5 - 1e-6
    assert abs(out[-1, 0] - clean[-1, 0]) < 3.0                          # the sample's progress is kept


def test_projection_and_nan_rows():
    path = np.array([[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]])
    s = project_arc_length(path, np.array([[[5.0, 1.0], [11.0, 4.0]]]))
    assert np.allclose(s, [[5.0, 14.0]])
    bad = np.full((1, 4, 2), np.nan)
    assert np.isnan(refine(bad, path, np.array([1.0]), np.array([13.89]), DT)).all()


def test_jitter_of_a_start_from_rest_is_not_turned_into_progress():
    # a start from rest at 1.5 m/s^2 along a straight path, every waypoint jittered by 0.15 m:
    # making the raw progress non-decreasing before the low-pass (session 2) read 0.20 m after
    # 0.4 s on average; the low-pass of the unclipped progress stays near the true 0.12 m
    tt = np.arange(64) * 0.1
    rng = np.random.default_rng(0)
    path = np.stack([np.linspace(0, 120, 121), np.zeros(121)], 1)[None]
    got = []
    for _ in range(200):
        s = 0.75 * tt ** 2 + rng.normal(0, 0.15, 64)
        s[0] = 0.0
        out = refine(np.stack([s, np.zeros(64)], 1)[None], path, np.array([0.0]), np.array([13.89]), 0.1)
        got.append(out[0, 4, 0])
        assert np.all(np.diff(out[0, :, 0]) >= -1e-9)            # never backwards
    assert np.mean(got) == pytest.approx(0.12, abs=0.05)
