"""How a trajectory is shown to the denoiser: start frame, per-waypoint normalisation, conditioning.

A trajectory is ``H`` = ``PriorSpec.horizon`` positions at ``PriorSpec.dt_s`` (default 64 x 0.1 s =
6.3 s after the start; point 0 is the start itself, so the executor can interpolate at 0.1 s).

1. **Start frame**: origin at the vehicle's start position, x along its start heading (REP 103 rad),
   y to its left. Trajectories, goals and reference points are rotated/translated into this frame,
   so the model never sees absolute positions or orientations; lane counts, widths and approach
   lengths only show through the shape of the reference path ahead.
2. **Normalisation**: per waypoint and axis, ``x_n = (x_local - mean[h]) / std[h]`` with the training
   set's statistics (stored in the checkpoint). Point 0 is always (0, 0) and is inpainted.
3. **Conditioning vector** (``cond_dim`` = 3 + 2 * n_ref = 19 by default):
   ``[v0 / v_max, goal_local / cond_scale_m (2), ref_local[k] / cond_scale_m (2 * n_ref)]`` where
   ``ref_local[k]`` is the reference path at arc length ``s0 + k * ref_spacing_m`` (k = 0..n_ref-1),
   ``s0`` the projection of the start onto the path; ``goal_local`` the desired position at the last
   waypoint.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from planner_node.prior.paths import arc_lengths, points_at_arc_lengths


@dataclass(frozen=True)
class PriorSpec:
    """Geometry/kinematics of the prior's trajectories (stored in and checked against checkpoints)."""

    horizon: int = 64
    dt_s: float = 0.1
    n_ref: int = 8
    ref_spacing_m: float = 12.0
    cond_scale_m: float = 50.0
    v_max_mps: float = 13.89
    accel_max_mps2: float = 2.6
    decel_max_mps2: float = 4.5

    def __post_init__(self) -> None:
        if self.horizon < 4 or self.n_ref < 2:
            raise ValueError(f"horizon must be >= 4 and n_ref >= 2, got {self.horizon}, {self.n_ref}")
        positive = ("dt_s", "ref_spacing_m", "cond_scale_m", "v_max_mps", "accel_max_mps2", "decel_max_mps2")
        for name in positive:
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"PriorSpec.{name} must be positive and finite, got {v}")

    @property
    def cond_dim(self) -> int:
        return 3 + 2 * self.n_ref

    @property
    def traj_dim(self) -> int:
        return 2 * self.horizon

    def to_dict(self) -> dict:
        return asdict(self)


def to_local(xy: np.ndarray, origin: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """World (B, ..., 2) -> start frame of each batch row (origin (B, 2), heading (B,))."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    shape = (-1,) + (1,) * (xy.ndim - 2)
    d = xy - origin.reshape((-1,) + (1,) * (xy.ndim - 2) + (2,))
    c = c.reshape(shape)
    s = s.reshape(shape)
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def to_world(local: np.ndarray, origin: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """Start frame (B, ..., 2) -> world."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    shape = (-1,) + (1,) * (local.ndim - 2)
    c = c.reshape(shape)
    s = s.reshape(shape)
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y], axis=-1) + origin.reshape((-1,) + (1,) * (local.ndim - 2) + (2,))


def torch_to_world(local: torch.Tensor, origin: torch.Tensor, heading_rad: torch.Tensor) -> torch.Tensor:
    """Torch version of :func:`to_world` for (B, S, H, 2) with origin (B, 2), heading (B,)."""
    c = torch.cos(heading_rad)[:, None, None]
    s = torch.sin(heading_rad)[:, None, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return torch.stack([x, y], dim=-1) + origin[:, None, None, :]


def reference_points_local(
    path: np.ndarray, s0_m: float, spec: PriorSpec, origin: np.ndarray, heading_rad: float
) -> np.ndarray:
    """The n_ref conditioning points of one path (n_ref, 2) in the start frame."""
    s = s0_m + spec.ref_spacing_m * np.arange(spec.n_ref)
    pts = points_at_arc_lengths(path, s)
    return to_local(pts[None], origin[None], np.array([heading_rad]))[0]


def build_condition(
    v0_mps: np.ndarray, goal_local: np.ndarray, ref_local: np.ndarray, spec: PriorSpec
) -> np.ndarray:
    """(B, cond_dim) float32 conditioning vectors; see the module docstring."""
    b = len(v0_mps)
    return np.concatenate(
        [
            (np.asarray(v0_mps, dtype=float) / spec.v_max_mps)[:, None],
            np.asarray(goal_local, dtype=float).reshape(b, 2) / spec.cond_scale_m,
            np.asarray(ref_local, dtype=float).reshape(b, 2 * spec.n_ref) / spec.cond_scale_m,
        ],
        axis=1,
    ).astype(np.float32)


@dataclass(frozen=True, eq=False)
class Normaliser:
    """Per-waypoint affine normalisation of start-frame trajectories (H, 2) mean and std, metres."""

    mean: np.ndarray
    std: np.ndarray

    @staticmethod
    def fit(local_trajs: np.ndarray, min_std_m: float = 0.05) -> Normaliser:
        mean = local_trajs.mean(axis=0)
        std = np.maximum(local_trajs.std(axis=0), min_std_m)
        return Normaliser(mean=mean.astype(np.float32), std=std.astype(np.float32))

    def encode(self, local: np.ndarray) -> np.ndarray:
        return ((local - self.mean) / self.std).astype(np.float32)

    def decode(self, norm: np.ndarray) -> np.ndarray:
        return norm * self.std + self.mean

    def torch(self, dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.as_tensor(self.mean, dtype=dtype), torch.as_tensor(self.std, dtype=dtype)


def path_start_arc_length(path: np.ndarray, xy: np.ndarray) -> float:
    """Arc length of the path point nearest to ``xy``."""
    from planner_node.prior.paths import project_onto_path

    s, _ = project_onto_path(path, np.asarray(xy, dtype=float)[None])
    return float(s[0])


__all__ = [
    "Normaliser",
    "PriorSpec",
    "arc_lengths",
    "build_condition",
    "path_start_arc_length",
    "reference_points_local",
    "to_local",
    "to_world",
    "torch_to_world",
]
