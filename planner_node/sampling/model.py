"""``ProfileDenoiser``: epsilon prediction on the K normalised control points of a speed profile.

An MLP sized for a few milliseconds per denoising step at B = 512 on one CPU thread: the input
projection of the concatenation [x (K), cond (C), sinusoidal(t) (time_dim)] to ``width``, ``depth``
pre-norm residual blocks ``h += W(SiLU(LayerNorm(h)))``, then LayerNorm, SiLU and a zero-initialised
output layer back to K. The input projection is split by its three inputs (a sum of three linear
maps is the linear map of the concatenation), so a sampler can embed the conditioning once per
query (:meth:`embed_condition`) and the timestep once per step (:meth:`embed_time`) instead of once
per row and step. Rows never interact (no batch statistics).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class ProfileDenoiserConfig:
    n_ctrl: int = 16
    cond_dim: int = 12
    width: int = 256
    depth: int = 3
    time_dim: int = 32
    num_train_timesteps: int = 100

    def __post_init__(self) -> None:
        for name in ("n_ctrl", "cond_dim", "width", "depth", "time_dim", "num_train_timesteps"):
            if getattr(self, name) <= 0:
                raise ValueError(f"ProfileDenoiserConfig.{name} must be positive, got {getattr(self, name)}")
        if self.time_dim % 2:
            raise ValueError(f"time_dim must be even, got {self.time_dim}")

    def to_dict(self) -> dict:
        return asdict(self)


class _Block(nn.Module):
    def __init__(self, width: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.lin = nn.Linear(width, width)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        return h + self.lin(torch.nn.functional.silu(self.norm(h)))


class ProfileDenoiser(nn.Module):
    """``forward(x (N, K), t (N,) or scalar long, cond (N, C)) -> eps (N, K)``."""

    def __init__(self, config: ProfileDenoiserConfig) -> None:
        super().__init__()
        self.config = config
        w = config.width
        self.in_x = nn.Linear(config.n_ctrl, w)
        self.in_cond = nn.Linear(config.cond_dim, w, bias=False)
        self.in_time = nn.Linear(config.time_dim, w, bias=False)
        self.blocks = nn.ModuleList(_Block(w) for _ in range(config.depth))
        self.out_norm = nn.LayerNorm(w)
        self.out = nn.Linear(w, config.n_ctrl)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)
        half = config.time_dim // 2
        freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=torch.float32) / half)
        self.register_buffer("freqs", freqs, persistent=False)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def embed_time(self, t: torch.Tensor | int) -> torch.Tensor:
        """(N, width) or (1, width) for a scalar timestep."""
        t = torch.as_tensor(t).reshape(-1).to(torch.float32)
        x = t[:, None] * (1000.0 / self.config.num_train_timesteps) * self.freqs[None]
        return self.in_time(torch.cat([torch.sin(x), torch.cos(x)], dim=1))

    def embed_condition(self, cond: torch.Tensor) -> torch.Tensor:
        """(N, width): the conditioning's share of the input projection."""
        return self.in_cond(cond)

    def denoise(self, x: torch.Tensor, time_emb: torch.Tensor, cond_emb: torch.Tensor) -> torch.Tensor:
        """eps from precomputed embeddings (they broadcast over rows)."""
        h = self.in_x(x) + cond_emb + time_emb
        for blk in self.blocks:
            h = blk(h)
        return self.out(torch.nn.functional.silu(self.out_norm(h)))

    def forward(self, x: torch.Tensor, t: torch.Tensor | int, cond: torch.Tensor) -> torch.Tensor:
        return self.denoise(x, self.embed_time(t), self.embed_condition(cond))
