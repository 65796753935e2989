"""Checkpoint round trip and every failure mode naming the file and `dsip train`."""

import pytest
import torch

from planner_node.prior.checkpoint import CheckpointError, load_prior, save_prior


def test_round_trip(tmp_path, tiny_prior):
    path = save_prior(tmp_path / "p.pt", tiny_prior)
    loaded = load_prior(path)
    assert loaded.spec == tiny_prior.spec
    assert loaded.schedule == tiny_prior.schedule
    x = torch.randn(2, 64, 2)
    t = torch.tensor([3, 7])
    c = torch.randn(2, 19)
    assert torch.allclose(loaded.model(x, t, c), tiny_prior.model(x, t, c))
    assert loaded.train_info == {"test": True}


def _expect(path, match):
    with pytest.raises(CheckpointError) as err:
        load_prior(path)
    msg = str(err.value)
    assert str(path) in msg and "dsip train" in msg
    assert match in msg


def test_missing(tmp_path):
    _expect(tmp_path / "nope.pt", "not found")


def test_corrupt(tmp_path, tiny_prior):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint" * 10)
    _expect(garbage, "cannot be read")
    good = save_prior(tmp_path / "p.pt", tiny_prior)
    truncated = tmp_path / "trunc.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    _expect(truncated, "cannot be read")


def _mutate(tmp_path, tiny_prior, fn, name):
    path = save_prior(tmp_path / "p.pt", tiny_prior)
    payload = torch.load(path, weights_only=True)
    fn(payload)
    out = tmp_path / name
    torch.save(payload, out)
    return out


def test_mismatched(tmp_path, tiny_prior):
    _expect(_mutate(tmp_path, tiny_prior, lambda p: p.update(version=99), "v.pt"), "version 99")
    _expect(_mutate(tmp_path, tiny_prior, lambda p: p.update(format="other"), "f.pt"), "not a dsip-prior")
    wide = _mutate(tmp_path, tiny_prior, lambda p: p["denoiser"].update(width=64), "w.pt")
    _expect(wide, "weights do not match")
    _expect(_mutate(tmp_path, tiny_prior, lambda p: p["spec"].update(horizon=32), "h.pt"), "does not match")
    _expect(_mutate(tmp_path, tiny_prior, lambda p: p["spec"].update(bogus=1), "s.pt"), "malformed")

    def nan(p):
        key = next(iter(p["state_dict"]))
        p["state_dict"][key] = p["state_dict"][key] * float("nan")

    _expect(_mutate(tmp_path, tiny_prior, nan, "nan.pt"), "NaN")
