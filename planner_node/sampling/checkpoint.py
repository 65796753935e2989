"""Checkpoint I/O of the profile prior: a versioned dict saved with ``torch.save``, read with weights_only.

Contents: ``format`` ("dsip-profile-prior"), ``version`` (``CHECKPOINT_VERSION``), ``spec``
(:class:`ProfileSpec`), ``schedule`` (:class:`NoiseSchedule`), ``denoiser``
(:class:`ProfileDenoiserConfig`), ``normaliser`` (mean/std per control point, m/s), ``state_dict``
(EMA weights), ``train`` (config, seed, wall time, final loss). Everything is checked on load; any
problem raises :class:`ProfileCheckpointError` naming the file and the command that rebuilds it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from planner_node.sampling.diffusion.schedule import NoiseSchedule
from planner_node.sampling.model import ProfileDenoiser, ProfileDenoiserConfig
from planner_node.sampling.representation import ControlNormaliser, ProfileSpec

CHECKPOINT_FORMAT = "dsip-profile-prior"
CHECKPOINT_VERSION = 1
DEFAULT_STEPS = 16000
RETRAIN_COMMAND = (
    f"python -m planner_node.sampling.train --out planner_node/models/profile_prior.pt "
    f"--steps {DEFAULT_STEPS} --seed 0"
)


class ProfileCheckpointError(RuntimeError):
    """A missing, corrupt or mismatched profile-prior checkpoint; ``path`` names the file."""

    def __init__(self, path: Path, what: str) -> None:
        super().__init__(f"profile prior checkpoint {path}: {what}; rebuild it with `{RETRAIN_COMMAND}`")
        self.path = path


def default_profile_checkpoint_path() -> Path:
    return Path(__file__).resolve().parent.parent / "models" / "profile_prior.pt"


@dataclass(frozen=True, eq=False)
class ProfilePrior:
    """A loaded profile prior: the denoiser (eval mode) and everything needed to sample it."""

    model: ProfileDenoiser
    normaliser: ControlNormaliser
    spec: ProfileSpec
    schedule: NoiseSchedule
    train_info: dict = field(default_factory=dict)
    path: Path | None = None


def save_profile_prior(path: Path | str, prior: ProfilePrior) -> Path:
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


def load_profile_prior(path: Path | str) -> ProfilePrior:
    """Load and check a checkpoint (CPU); raises :class:`ProfileCheckpointError` on any problem."""
    path = Path(path)
    if not path.is_file():
        raise ProfileCheckpointError(path, "file not found")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for truncated/garbage files
        what = f"cannot be read ({exc.__class__.__name__}: {str(exc)[:120]})"
        raise ProfileCheckpointError(path, what) from exc
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ProfileCheckpointError(path, f"not a {CHECKPOINT_FORMAT} checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise ProfileCheckpointError(
            path, f"version {payload.get('version')!r}, this code reads version {CHECKPOINT_VERSION}")
    try:
        spec = ProfileSpec(**payload["spec"])
        schedule = NoiseSchedule(**payload["schedule"])
        config = ProfileDenoiserConfig(**payload["denoiser"])
        mean = payload["normaliser"]["mean"].cpu().numpy()
        std = payload["normaliser"]["std"].cpu().numpy()
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        what = f"malformed configuration ({exc.__class__.__name__}: {exc})"
        raise ProfileCheckpointError(path, what) from exc
    if config.n_ctrl != spec.n_ctrl or config.cond_dim != spec.cond_dim:
        raise ProfileCheckpointError(path, f"denoiser (K={config.n_ctrl}, cond={config.cond_dim}) does not "
                                           f"match its spec (K={spec.n_ctrl}, cond={spec.cond_dim})")
    if config.num_train_timesteps != schedule.num_train_timesteps:
        raise ProfileCheckpointError(path, "denoiser and noise schedule disagree on the number of timesteps")
    if mean.shape != (spec.n_ctrl,) or std.shape != (spec.n_ctrl,) or not np.all(std > 0):
        raise ProfileCheckpointError(path, f"normaliser shape {mean.shape}/{std.shape} does not match K")
    model = ProfileDenoiser(config)
    try:
        model.load_state_dict(payload["state_dict"])
    except (RuntimeError, KeyError, TypeError) as exc:
        raise ProfileCheckpointError(
            path, f"weights do not match the denoiser configuration ({str(exc)[:160]})") from exc
    for name, tensor in model.state_dict().items():
        if not torch.isfinite(tensor).all():
            raise ProfileCheckpointError(path, f"weight {name} contains NaN or inf")
    model.eval()
    for p in model.parameters():
        p.requires_grad_(False)
    return ProfilePrior(model=model, normaliser=ControlNormaliser(mean=mean, std=std), spec=spec,
                        schedule=schedule, train_info=dict(payload.get("train", {})), path=path)


_DEFAULT: dict[str, ProfilePrior] = {}


def load_default_profile_prior(*, cache: bool = True) -> ProfilePrior:
    """The shipped prior, ``planner_node/models/profile_prior.pt`` (cached after the first load)."""
    if cache and "cpu" in _DEFAULT:
        return _DEFAULT["cpu"]
    prior = load_profile_prior(default_profile_checkpoint_path())
    if cache:
        _DEFAULT["cpu"] = prior
    return prior
