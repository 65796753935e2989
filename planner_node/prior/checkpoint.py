"""Checkpoint I/O of the prior: a versioned dict saved with ``torch.save``, loaded with weights_only.

Contents: ``format`` ("dsip-prior"), ``version`` (``CHECKPOINT_VERSION``), ``spec``
(:class:`PriorSpec`), ``schedule`` (:class:`NoiseSchedule`), ``denoiser`` (:class:`DenoiserConfig`),
``normaliser`` (mean/std per waypoint), ``state_dict`` (EMA weights), ``train`` (seed, steps, final
loss, data description). Everything is checked on load; any problem raises :class:`CheckpointError`
naming the file and the command that rebuilds it (``dsip train``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from planner_node.diffusion.schedule import NoiseSchedule
from planner_node.prior.model import DenoiserConfig, MlpDenoiser
from planner_node.prior.representation import Normaliser, PriorSpec

CHECKPOINT_FORMAT = "dsip-prior"
CHECKPOINT_VERSION = 1
RETRAIN_HINT = "retrain it with `dsip train` (writes planner_node/models/prior.pt)"


class CheckpointError(RuntimeError):
    """A missing, corrupt or mismatched prior checkpoint."""


def default_checkpoint_path() -> Path:
    return Path(__file__).resolve().parent.parent / "models" / "prior.pt"


@dataclass(frozen=True, eq=False)
class Prior:
    """A loaded prior: the denoiser (eval mode) and everything needed to use it."""

    model: MlpDenoiser
    normaliser: Normaliser
    spec: PriorSpec
    schedule: NoiseSchedule
    train_info: dict = field(default_factory=dict)
    path: Path | None = None


def save_prior(path: Path | str, prior: Prior) -> Path:
    """Write ``prior`` atomically (temp file + rename) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "spec": prior.spec.to_dict(),
        "schedule": prior.schedule.to_dict(),
        "denoiser": prior.model.config.to_dict(),
        "normaliser": {
            "mean": torch.as_tensor(np.asarray(prior.normaliser.mean, dtype=np.float32)),
            "std": torch.as_tensor(np.asarray(prior.normaliser.std, dtype=np.float32)),
        },
        "state_dict": {k: v.detach().cpu().clone() for k, v in prior.model.state_dict().items()},
        "train": dict(prior.train_info),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(payload, tmp)
    tmp.replace(path)
    return path


def _fail(path: Path, what: str) -> CheckpointError:
    return CheckpointError(f"prior checkpoint {path}: {what}; {RETRAIN_HINT}")


def load_prior(path: Path | str, *, device: str | torch.device = "cpu") -> Prior:
    """Load and check a checkpoint; raises :class:`CheckpointError` naming the file on any problem."""
    path = Path(path)
    if not path.is_file():
        raise _fail(path, "file not found")
    try:
        payload = torch.load(path, map_location=device, weights_only=True)
    except Exception as exc:  # torch raises many types for truncated/garbage files
        raise _fail(path, f"cannot be read ({exc.__class__.__name__}: {str(exc)[:120]})") from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise _fail(path, f"not a {CHECKPOINT_FORMAT} checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise _fail(path, f"version {payload.get('version')!r}, this code reads version {CHECKPOINT_VERSION}")
    try:
        spec = PriorSpec(**payload["spec"])
        schedule = NoiseSchedule(**payload["schedule"])
        config = DenoiserConfig(**payload["denoiser"])
        mean = payload["normaliser"]["mean"].cpu().numpy()
        std = payload["normaliser"]["std"].cpu().numpy()
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise _fail(path, f"malformed configuration ({exc.__class__.__name__}: {exc})") from exc
    if config.horizon != spec.horizon or config.cond_dim != spec.cond_dim:
        raise _fail(path, f"denoiser (H={config.horizon}, cond={config.cond_dim}) does not match its spec "
                          f"(H={spec.horizon}, cond={spec.cond_dim})")
    if config.num_train_timesteps != schedule.num_train_timesteps:
        raise _fail(path, "denoiser and noise schedule disagree on the number of timesteps")
    if mean.shape != (spec.horizon, 2) or std.shape != (spec.horizon, 2) or not np.all(std > 0):
        raise _fail(path, f"normaliser shape {mean.shape}/{std.shape} does not match horizon {spec.horizon}")
    model = MlpDenoiser(config)
    try:
        model.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise _fail(path, f"weights do not match the denoiser configuration ({str(exc)[:160]})") from exc
    for name, tensor in model.state_dict().items():
        if not torch.isfinite(tensor).all():
            raise _fail(path, f"weight {name} contains NaN or inf")
    model.to(device).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return Prior(model=model, normaliser=Normaliser(mean=mean, std=std), spec=spec, schedule=schedule,
                 train_info=dict(payload.get("train", {})), path=path)


_DEFAULT: dict[str, Prior] = {}


def load_default_prior(*, device: str = "cpu", cache: bool = True) -> Prior:
    """The shipped prior (``planner_node/models/prior.pt``), cached per device."""
    if cache and device in _DEFAULT:
        return _DEFAULT[device]
    prior = load_prior(default_checkpoint_path(), device=device)
    if cache:
        _DEFAULT[device] = prior
    return prior
