"""The variance schedule beta_1..beta_M shared by training and every scheduler (eq. 13)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch


@dataclass(frozen=True)
class NoiseSchedule:
    """``num_train_timesteps`` = M; ``kind`` "cosine" (Nichol & Dhariwal) or "linear"."""

    num_train_timesteps: int = 100
    kind: str = "cosine"
    beta_start: float = 1e-4
    beta_end: float = 0.02
    max_beta: float = 0.999

    def __post_init__(self) -> None:
        if self.num_train_timesteps < 2:
            raise ValueError(f"num_train_timesteps must be >= 2, got {self.num_train_timesteps}")
        if self.kind not in ("cosine", "linear"):
            raise ValueError(f"schedule kind must be 'cosine' or 'linear', got {self.kind!r}")

    def betas(self) -> torch.Tensor:
        """beta_m for m = 1..M as a float64 tensor of length M (index m-1)."""
        m = self.num_train_timesteps
        if self.kind == "linear":
            return torch.linspace(self.beta_start, self.beta_end, m, dtype=torch.float64)

        def abar(t: float) -> float:
            return math.cos((t / m + 0.008) / 1.008 * math.pi / 2) ** 2

        b = [min(1 - abar(i + 1) / abar(i), self.max_beta) for i in range(m)]
        return torch.tensor(b, dtype=torch.float64)

    def alphas_cumprod(self) -> torch.Tensor:
        return torch.cumprod(1.0 - self.betas(), dim=0)

    def to_dict(self) -> dict:
        return asdict(self)


def make_scheduler(name: str, schedule: NoiseSchedule, **kwargs):
    """A scheduler by name: "ddpm" or "ddim" (kwargs go to its constructor)."""
    from planner_node.sampling.diffusion.ddim import DDIMScheduler
    from planner_node.sampling.diffusion.ddpm import DDPMScheduler

    if name == "ddpm":
        return DDPMScheduler(schedule, **kwargs)
    if name == "ddim":
        return DDIMScheduler(schedule, **kwargs)
    raise ValueError(f"unknown scheduler {name!r}: use 'ddpm' or 'ddim'")
