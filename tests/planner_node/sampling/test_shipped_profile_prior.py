"""The shipped profile prior loads by default and its raw samples are feasible on held-out queries."""

import numpy as np

from planner_node.sampling import default_profile_checkpoint_path, load_default_profile_prior
from planner_node.sampling.bench import heldout_queries
from planner_node.sampling.sampler import ProfileSampler


def test_shipped_checkpoint_raw_samples_are_valid():
    path = default_profile_checkpoint_path()
    assert path.stat().st_size < 5_000_000
    prior = load_default_profile_prior()
    assert prior.spec.horizon == 64 and prior.spec.dt_s == 0.1
    queries, _ = heldout_queries(256, seed=4242, spec=prior.spec)
    res = ProfileSampler(prior).sample(queries)
    assert res.valid_raw.mean() >= 0.9
    # and they meet their windows (loose bounds, well above what the model reaches: see the card)
    assert np.percentile(res.window_error[..., 0], 95) < 2.0
    assert np.percentile(res.window_error[..., 1], 95) < 1.5
