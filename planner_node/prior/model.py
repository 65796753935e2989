"""``MlpDenoiser``: epsilon prediction with an MLP on the flattened (H, 2) trajectory.

Sized for real time on 2 CPU cores (see the notes: an MLP is ~15x faster per step than MMD's
temporal U-Net): input projection 2H -> width, ``depth`` pre-norm residual blocks
``h += W(SiLU(LayerNorm(h) + e))`` where ``e`` embeds [sinusoidal(t), cond], output width -> 2H
(zero-initialised). Rows of a batch never interact (no batch statistics), so a vehicle's sample
cannot depend on other vehicles in the same forward pass.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class DenoiserConfig:
    horizon: int = 64
    cond_dim: int = 19
    width: int = 512
    depth: int = 4
    time_dim: int = 64
    num_train_timesteps: int = 100

    def __post_init__(self) -> None:
        for name in ("horizon", "cond_dim", "width", "depth", "time_dim", "num_train_timesteps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"DenoiserConfig.{name} must be positive, got {getattr(self, name)}")
        if self.time_dim % 2:
            raise ValueError(f"time_dim must be even, got {self.time_dim}")

    def to_dict(self) -> dict:
        return asdict(self)


class _Block(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.lin = nn.Linear(width, width)

    def forward(self, h: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        return h + self.lin(torch.nn.functional.silu(self.norm(h) + e))


class MlpDenoiser(nn.Module):
    """``forward(x (N, H, 2), t (N,) long, cond (N, cond_dim)) -> eps (N, H, 2)``."""

    def __init__(self, config: DenoiserConfig) -> None:
        super().__init__()
        self.config = config
        d = 2 * config.horizon
        self.inp = nn.Linear(d, config.width)
        self.emb = nn.Sequential(
            nn.Linear(config.time_dim + config.cond_dim, config.width),
            nn.SiLU(),
            nn.Linear(config.width, config.width),
        )
        self.blocks = nn.ModuleList(_Block(config.width) for _ in range(config.depth))
        self.out_norm = nn.LayerNorm(config.width)
        self.out = nn.Linear(config.width, d)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        half = config.time_dim // 2
        freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32) / half)
        self.register_buffer("freqs", freqs, persistent=False)

    def time_embedding(self, t: torch.Tensor) -> torch.Tensor:
        x = t.to(torch.float32)[:, None] * (1000.0 / self.config.num_train_timesteps) * self.freqs[None]
        return torch.cat([torch.sin(x), torch.cos(x)], dim=1)

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        n = x.shape[0]
        if t.ndim == 0:
            t = t.expand(n)
        e = self.emb(torch.cat([self.time_embedding(t), cond], dim=1))
        h = self.inp(x.reshape(n, -1))
        for blk in self.blocks:
            h = blk(h, e)
        out = self.out(torch.nn.functional.silu(self.out_norm(h)))
        return out.reshape(x.shape)
