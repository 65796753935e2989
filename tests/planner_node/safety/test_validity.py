"""Which sampled trajectories may be executed: the lane-deviation kernel against brute force and the
bounds of ``valid_trajectories``."""

import numpy as np

from planner_node.safety import validity


def test_nearest_vertex_distance_is_the_brute_force_minimum():
    rng = np.random.default_rng(3)
    paths = rng.uniform(0, 50, (3, 40, 2))
    xy = rng.uniform(0, 50, (3, 10, 2))
    want = np.sqrt(((xy[:, :, None] - paths[:, None]) ** 2).sum(-1).min(-1))
    np.testing.assert_allclose(validity.nearest_vertex_distance(xy, paths), want, atol=1e-12)


def test_a_trajectory_is_valid_only_near_its_path_inside_the_map_and_within_the_bounds():
    tt = np.arange(64) * 0.1
    path = np.stack([np.arange(-50.0, 150.0), np.zeros(200)], axis=1)
    good = np.stack([10.0 * tt, np.zeros(64)], axis=1)
    off_lane = good + np.array([0.0, 3.0])
    too_fast = np.stack([20.0 * tt, np.zeros(64)], axis=1)
    jump = good.copy()
    jump[30:, 0] += 2.0                          # 20 m/s^2 for a step
    outside = good + np.array([120.0, 0.0])
    nan = good.copy()
    nan[5, 1] = np.nan
    xy = np.stack([good, off_lane, too_fast, jump, outside, nan])
    n = len(xy)
    got = validity.valid_trajectories(
        xy, np.repeat(path[None], n, axis=0), np.full(n, 10.0), np.full(n, 13.89),
        (-100.0, -50.0, 100.0, 50.0), map_margin_m=5.0, max_speed_margin_mps=0.5, max_step_accel_mps2=8.0,
        max_accel_mps2=5.0, max_lane_deviation_m=2.5, dt_s=0.1)
    assert got.tolist() == [True, False, False, False, False, False]
