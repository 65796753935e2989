"""Training lowers the loss and is deterministic; checkpoints round-trip and fail loudly."""

import pytest
import torch

from planner_node.sampling.checkpoint import (
    ProfileCheckpointError,
    load_profile_prior,
    save_profile_prior,
)
from planner_node.sampling.train import ProfileTrainConfig, main, train_profile_prior


def small(seed: int, steps: int) -> ProfileTrainConfig:
    return ProfileTrainConfig(seed=seed, steps=steps, batch_size=64, n_samples=1500, width=32, depth=1,
                              warmup_steps=20, num_train_timesteps=50)


def test_training_lowers_the_loss():
    result = train_profile_prior(small(0, 200), progress=None)
    assert result.losses.shape == (200,)
    assert result.losses[-40:].mean() < 0.6 * result.losses[:20].mean()


def test_same_seed_same_weights():
    a = train_profile_prior(small(3, 15), progress=None)
    b = train_profile_prior(small(3, 15), progress=None)
    c = train_profile_prior(small(4, 15), progress=None)
    sa, sb, sc = (r.prior.model.state_dict() for r in (a, b, c))
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_round_trip_and_cli(tmp_path):
    out = tmp_path / "p.pt"
    assert main(["--out", str(out), "--steps", "4", "--seed", "0", "--n-samples", "2000", "--width", "32",
                 "--depth", "1", "--batch-size", "64", "--log-every", "2"]) == 0
    assert (tmp_path / "p_loss.png").stat().st_size > 1000
    loaded = load_profile_prior(out)
    save_profile_prior(tmp_path / "q.pt", loaded)
    again = load_profile_prior(tmp_path / "q.pt")
    sa, sb = loaded.model.state_dict(), again.model.state_dict()
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert (loaded.normaliser.mean == again.normaliser.mean).all()
    assert again.spec == loaded.spec and again.schedule == loaded.schedule
    assert again.train_info["config"]["seed"] == 0


def test_missing_and_corrupt_checkpoints_raise_a_typed_error(tmp_path):
    with pytest.raises(ProfileCheckpointError, match="file not found") as err:
        load_profile_prior(tmp_path / "nope.pt")
    assert "python -m planner_node.sampling.train" in str(err.value)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ProfileCheckpointError, match="cannot be read") as err:
        load_profile_prior(bad)
    assert str(bad) in str(err.value) and err.value.path == bad
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(ProfileCheckpointError, match="not a dsip-profile-prior"):
        load_profile_prior(tmp_path / "other.pt")
