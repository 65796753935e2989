"""DDPM training of the profile prior (``dsip train``, or
``python -m planner_node.sampling.train --out PATH --steps N --seed 0``).

Per step: a batch of normalised control-point vectors x0 (:mod:`planner_node.sampling.data`) with
their conditioning, t ~ U{0..M-1}, noise ~ N(0, I), x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise
(the scheduler's ``add_noise``); the first two control points (fixed by v0 and a0) are inpainted with
their clean values and left out of the loss; the loss is the MSE between predicted and true noise.
AdamW with linear warm-up and cosine decay, gradient clipping, an EMA of the weights (what is saved).
Data, initialisation and batch order all derive from ``seed``: the same command on the same
machine and torch build writes the same weights.
"""

from __future__ import annotations

import argparse
import copy
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from planner_node.sampling.checkpoint import DEFAULT_STEPS, ProfilePrior, save_profile_prior
from planner_node.sampling.data import generate_profiles
from planner_node.sampling.diffusion import DDPMScheduler, NoiseSchedule
from planner_node.sampling.model import ProfileDenoiser, ProfileDenoiserConfig
from planner_node.sampling.representation import ControlNormaliser, ProfileSpec

N_FIXED = 2  # control points fixed by the start (inpainted)


@dataclass(frozen=True)
class ProfileTrainConfig:
    seed: int = 0
    steps: int = DEFAULT_STEPS
    batch_size: int = 512
    lr: float = 2e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 300
    ema_decay: float = 0.999
    n_samples: int = 300_000
    width: int = 256
    depth: int = 3
    num_train_timesteps: int = 100
    schedule_kind: str = "cosine"
    threads: int = 1

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "n_samples", "width", "depth", "threads", "num_train_timesteps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ProfileTrainConfig.{name} must be positive, got {getattr(self, name)}")
        if not 0.0 < self.ema_decay < 1.0:
            raise ValueError(f"ema_decay must be in (0, 1), got {self.ema_decay}")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")


@dataclass(frozen=True)
class ProfileTrainResult:
    prior: ProfilePrior
    losses: np.ndarray  # per step, raw model
    wall_s: float


def _print_progress(step: int, total: int, loss: float, elapsed: float) -> None:
    eta = elapsed / step * (total - step)
    print(f"step {step}/{total} loss {loss:.5f} elapsed {elapsed:.0f}s eta {eta:.0f}s", file=sys.stderr,
          flush=True)


def train_profile_prior(
    config: ProfileTrainConfig,
    spec: ProfileSpec | None = None,
    *,
    log_every: int = 500,
    progress: Callable[[int, int, float, float], None] | None = _print_progress,
) -> ProfileTrainResult:
    spec = spec or ProfileSpec()
    torch.manual_seed(config.seed)
    torch.set_num_threads(config.threads)
    data = generate_profiles(config.n_samples, config.seed, spec)
    normaliser = ControlNormaliser.fit(data.ctrl)
    x0_all = torch.as_tensor(normaliser.encode(data.ctrl))
    cond_all = torch.as_tensor(data.condition(spec))
    schedule = NoiseSchedule(num_train_timesteps=config.num_train_timesteps, kind=config.schedule_kind)
    forward = DDPMScheduler(schedule)  # only its add_noise (eq. 13)
    model_cfg = ProfileDenoiserConfig(n_ctrl=spec.n_ctrl, cond_dim=spec.cond_dim, width=config.width,
                                      depth=config.depth, num_train_timesteps=config.num_train_timesteps)
    model = ProfileDenoiser(model_cfg)
    ema = copy.deepcopy(model).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)

    def lr_at(step: int) -> float:
        if step < config.warmup_steps:
            return config.lr * (step + 1) / config.warmup_steps
        frac = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
        return config.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))

    gen = torch.Generator().manual_seed(config.seed + 1)
    n = x0_all.shape[0]
    losses = np.empty(config.steps, dtype=np.float32)
    t0 = time.perf_counter()
    for step in range(config.steps):
        idx = torch.randint(0, n, (config.batch_size,), generator=gen)
        t = torch.randint(0, config.num_train_timesteps, (config.batch_size,), generator=gen)
        noise = torch.randn((config.batch_size, spec.n_ctrl), generator=gen)
        x0 = x0_all[idx]
        xt = forward.add_noise(x0, noise, t)
        xt[:, :N_FIXED] = x0[:, :N_FIXED]  # inpaint the start
        pred = model(xt, t, cond_all[idx])
        loss = torch.nn.functional.mse_loss(pred[:, N_FIXED:], noise[:, N_FIXED:])
        for g in opt.param_groups:
            g["lr"] = lr_at(step)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        decay = min(config.ema_decay, (1 + step) / (10 + step))
        with torch.no_grad():
            for pe, pm in zip(ema.parameters(), model.parameters(), strict=True):
                pe.lerp_(pm, 1 - decay)
        losses[step] = loss.item()
        if progress is not None and ((step + 1) % log_every == 0 or step + 1 == config.steps):
            window = losses[max(0, step + 1 - log_every): step + 1]
            progress(step + 1, config.steps, float(window.mean()), time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    info = {
        "config": asdict(config),
        "torch": str(torch.__version__),
        "wall_s": round(wall, 1),
        "final_loss_mean_last_500": float(losses[-500:].mean()),
        "parameters": model.num_parameters(),
        "data": f"planner_node.sampling.data.generate_profiles({config.n_samples}, seed={config.seed})",
    }
    prior = ProfilePrior(model=ema, normaliser=normaliser, spec=spec, schedule=schedule, train_info=info)
    return ProfileTrainResult(prior=prior, losses=losses, wall_s=wall)


def save_loss_curve(losses: np.ndarray, path: Path | str, title: str = "profile prior training loss") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    k = max(1, len(losses) // 100)
    smooth = np.convolve(losses, np.ones(k) / k, mode="valid")
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(np.arange(len(losses)), losses, alpha=0.25, lw=0.5, label="per step")
    ax.plot(np.arange(len(smooth)) + k // 2, smooth, lw=1.5, label=f"moving mean ({k})")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("epsilon MSE (free control points)")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def loss_png_path(out: Path | str) -> Path:
    out = Path(out)
    return out.with_name(out.stem + "_loss.png")


def add_arguments(p: argparse.ArgumentParser, default_out: Path | None = None) -> None:
    """The training options (``main``'s, and ``dsip train``'s with the shipped checkpoint as the
    default ``--out``)."""
    p.add_argument("--out", type=Path, required=default_out is None, default=default_out,
                   help="checkpoint to write (the loss PNG goes next to it)"
                        + ("" if default_out is None else f"; default {default_out}"))
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--batch-size", type=int, default=ProfileTrainConfig.batch_size)
    p.add_argument("--n-samples", type=int, default=ProfileTrainConfig.n_samples)
    p.add_argument("--width", type=int, default=ProfileTrainConfig.width)
    p.add_argument("--depth", type=int, default=ProfileTrainConfig.depth)
    p.add_argument("--lr", type=float, default=ProfileTrainConfig.lr)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--log-every", type=int, default=500, help="progress line every N steps")


def run(args: argparse.Namespace) -> int:
    """Train with the options of ``add_arguments`` and write the checkpoint and its loss curve;
    a bad option raises ValueError."""
    config = ProfileTrainConfig(seed=args.seed, steps=args.steps, batch_size=args.batch_size,
                                n_samples=args.n_samples, width=args.width, depth=args.depth, lr=args.lr,
                                threads=args.threads)
    result = train_profile_prior(config, log_every=max(1, args.log_every))
    save_profile_prior(args.out, result.prior)
    png = save_loss_curve(result.losses, loss_png_path(args.out))
    print(f"wrote {args.out} and {png}: {result.wall_s:.0f}s, final loss "
          f"{result.prior.train_info['final_loss_mean_last_500']:.5f}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None, prog: str = "python -m planner_node.sampling.train",
         default_out: Path | None = None) -> int:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    add_arguments(p, default_out)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
