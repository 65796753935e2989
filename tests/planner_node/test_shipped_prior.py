"""The shipped checkpoint loads by default and plans sensibly on a layout it was not trained on."""

import numpy as np

from planner_node.prior import load_default_prior
from planner_node.prior.evaluate import eval_queries, trajectory_metrics, with_disks
from planner_node.prior.layouts import heldout_paths
from planner_node.sampling import SamplerConfig, TrajectorySampler


def test_shipped_prior_on_heldout_layout():
    prior = load_default_prior()
    assert prior.spec.horizon == 64 and prior.spec.dt_s == 0.1
    paths, junction, _ = heldout_paths()
    queries, reference = eval_queries(paths, junction, 24, seed=4242)
    sampler = TrajectorySampler(prior, SamplerConfig(threads=1))
    res = sampler.sample(queries)
    m = trajectory_metrics(res.best_xy_m, queries)
    # bounds well above what the shipped model reaches (see prior.md) and far below a broken model
    assert m["lane_deviation_mean_m"] < 0.3
    assert m["goal_error_m"] < 1.0
    assert m["speed_limit_violations"] == 0
    np.testing.assert_allclose(res.best_xy_m[:, 0], [q.start_xy_m for q in queries], atol=1e-4)
    # the learned prior is what makes the motion plausible: guidance alone is far rougher
    g = TrajectorySampler(prior, SamplerConfig(threads=1, use_prior=False)).sample(queries)
    assert trajectory_metrics(g.best_xy_m, queries)["p95_max_accel_mps2"] > 2 * m["p95_max_accel_mps2"]
    disks = with_disks(queries, reference, seed=1)
    md = trajectory_metrics(sampler.sample(disks).best_xy_m, disks)
    assert md["disk_violations"] <= 24  # at most ~1 waypoint per vehicle left inside its disk
