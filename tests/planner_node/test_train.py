"""Training is deterministic with a seed and writes a loadable checkpoint + loss curve."""

import torch

from planner_node.prior.checkpoint import load_prior
from planner_node.prior.train import TrainConfig, train_and_save, train_prior


def tiny(seed: int) -> TrainConfig:
    return TrainConfig(seed=seed, steps=6, batch_size=32, n_samples=600, width=32, depth=1,
                       warmup_steps=2, num_train_timesteps=20, threads=1, device="cpu")


def test_same_seed_same_weights(tmp_path):
    a = train_prior(tiny(3), progress=None)
    b = train_prior(tiny(3), progress=None)
    c = train_prior(tiny(4), progress=None)
    sa, sb, sc = (r.prior.model.state_dict() for r in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)
    assert (a.losses == b.losses).all()


def test_train_and_save_round_trip(tmp_path):
    result = train_and_save(tiny(0), tmp_path / "p.pt", tmp_path / "loss.png")
    assert (tmp_path / "loss.png").stat().st_size > 1000
    loaded = load_prior(tmp_path / "p.pt")
    assert loaded.train_info["config"]["seed"] == 0
    assert loaded.model.config.width == 32
    assert result.losses.shape == (6,)
