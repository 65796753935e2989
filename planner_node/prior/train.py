"""DDPM training of the prior (epsilon prediction, eq. 13 forward process, EMA) behind ``dsip train``.

Per step: draw a batch of normalised start-frame trajectories x0 with their conditioning vectors,
t ~ U{0..M-1}, noise ~ N(0, I), x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) noise; waypoint 0 (the
start, known at planning time) is inpainted with its clean value and excluded from the loss; the
loss is the MSE between the predicted and the true noise. AdamW with linear warm-up and cosine decay;
an EMA of the weights (decay ``ema_decay``) is what gets saved. Data, initialisation and batch order
all derive from ``seed`` (``torch.manual_seed`` + numpy Generators), so the same config on the same
machine/torch build reproduces the checkpoint.
"""

from __future__ import annotations

import copy
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from planner_node.diffusion.schedule import NoiseSchedule
from planner_node.prior.checkpoint import Prior, save_prior
from planner_node.prior.data import generate_dataset
from planner_node.prior.layouts import training_paths
from planner_node.prior.model import DenoiserConfig, MlpDenoiser
from planner_node.prior.representation import Normaliser, PriorSpec


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    steps: int = 20000
    batch_size: int = 512
    lr: float = 1e-3
    weight_decay: float = 1e-4
    warmup_steps: int = 300
    ema_decay: float = 0.999
    n_samples: int = 200_000
    width: int = 384
    depth: int = 4
    num_train_timesteps: int = 100
    schedule_kind: str = "cosine"
    threads: int = 1
    device: str = "auto"

    def __post_init__(self) -> None:
        for name in ("steps", "batch_size", "n_samples", "width", "depth", "threads"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrainConfig.{name} must be positive, got {getattr(self, name)}")
        if not (0.0 < self.ema_decay < 1.0):
            raise ValueError(f"ema_decay must be in (0, 1), got {self.ema_decay}")
        if not self.lr > 0:
            raise ValueError(f"lr must be positive, got {self.lr}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"device must be auto, cpu or cuda, got {self.device!r}")


@dataclass(frozen=True)
class TrainResult:
    prior: Prior
    losses: np.ndarray       # per step (raw model)
    wall_s: float


def resolve_device(name: str) -> torch.device:
    if name == "cuda" or (name == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ValueError("device 'cuda' requested but torch sees no CUDA device; use --device cpu")
        return torch.device("cuda")
    return torch.device("cpu")


def _progress(step: int, total: int, loss: float, t0: float, stream=sys.stderr) -> None:
    frac = step / total
    bar = "#" * int(30 * frac)
    elapsed = time.perf_counter() - t0
    eta = elapsed / frac - elapsed if frac > 0 else float("nan")
    stream.write(f"\rtrain [{bar:<30}] {step}/{total} loss {loss:.4f} {elapsed:5.0f}s eta {eta:5.0f}s")
    if step == total:
        stream.write("\n")
    stream.flush()


def train_prior(
    config: TrainConfig,
    spec: PriorSpec | None = None,
    *,
    progress: Callable[[int, int, float, float], None] | None = _progress,
) -> TrainResult:
    spec = spec or PriorSpec()
    torch.manual_seed(config.seed)
    if config.threads:
        torch.set_num_threads(config.threads)
    device = resolve_device(config.device)
    paths, junction, _names = training_paths()
    data = generate_dataset(paths, config.n_samples, spec, config.seed, junction_arc_lengths_m=junction)
    normaliser = Normaliser.fit(data.local_xy_m)
    x0_all = torch.as_tensor(normaliser.encode(data.local_xy_m), device=device)
    cond_all = torch.as_tensor(data.cond, device=device)
    schedule = NoiseSchedule(num_train_timesteps=config.num_train_timesteps, kind=config.schedule_kind)
    abar = schedule.alphas_cumprod().to(torch.float32).to(device)
    model_cfg = DenoiserConfig(horizon=spec.horizon, cond_dim=spec.cond_dim, width=config.width,
                               depth=config.depth, num_train_timesteps=config.num_train_timesteps)
    model = MlpDenoiser(model_cfg).to(device)
    ema = copy.deepcopy(model).eval()
    for p in ema.parameters():
        p.requires_grad_(False)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)

    def lr_at(step: int) -> float:
        if step < config.warmup_steps:
            return config.lr * (step + 1) / config.warmup_steps
        frac = (step - config.warmup_steps) / max(1, config.steps - config.warmup_steps)
        return config.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * frac)))

    gen = torch.Generator(device="cpu").manual_seed(config.seed + 1)
    n = x0_all.shape[0]
    losses = np.empty(config.steps, dtype=np.float32)
    t0 = time.perf_counter()
    for step in range(config.steps):
        idx = torch.randint(0, n, (config.batch_size,), generator=gen).to(device)
        t = torch.randint(0, config.num_train_timesteps, (config.batch_size,), generator=gen).to(device)
        noise = torch.randn((config.batch_size, spec.horizon, 2), generator=gen).to(device)
        x0 = x0_all[idx]
        a = abar[t][:, None, None]
        xt = a.sqrt() * x0 + (1 - a).sqrt() * noise
        xt[:, 0] = x0[:, 0]  # inpaint the start
        pred = model(xt, t, cond_all[idx])
        loss = torch.nn.functional.mse_loss(pred[:, 1:], noise[:, 1:])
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
        if progress is not None and (step % 50 == 0 or step + 1 == config.steps):
            progress(step + 1, config.steps, float(losses[max(0, step - 49): step + 1].mean()), t0)
    wall = time.perf_counter() - t0
    ema = ema.cpu().eval()
    info = {
        "config": asdict(config),
        "device": str(device),
        "torch": str(torch.__version__),
        "wall_s": round(wall, 1),
        "final_loss_mean_last_500": float(losses[-500:].mean()),
        "n_paths": len(paths),
        "data": "synthetic 4-leg junctions, planner_node.prior.layouts.training_layouts()",
    }
    prior = Prior(model=ema, normaliser=normaliser, spec=spec, schedule=schedule, train_info=info)
    return TrainResult(prior=prior, losses=losses, wall_s=wall)


def save_loss_curve(losses: np.ndarray, path: Path | str, title: str = "prior training loss") -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    k = max(1, len(losses) // 200)
    smooth = np.convolve(losses, np.ones(k) / k, mode="valid")
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    ax.plot(np.arange(len(losses)), losses, alpha=0.25, lw=0.5, label="per step")
    ax.plot(np.arange(len(smooth)) + k // 2, smooth, lw=1.5, label=f"moving mean ({k})")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("epsilon MSE")
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def train_and_save(config: TrainConfig, out: Path | str, loss_png: Path | str | None) -> TrainResult:
    result = train_prior(config)
    save_prior(out, result.prior)
    if loss_png is not None:
        save_loss_curve(result.losses, loss_png)
    return result
