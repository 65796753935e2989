"""The low-level (single-vehicle) planner interface the CBS layer calls, batched.

``LowLevelPlanner.plan(batch)`` returns world-frame trajectories ``(B, T, 2)`` for every row of a
``PlanningBatch``: point 0 is the start position (the state's time), point k is the target
``k * time_step_s`` later. The CBS search never knows what is behind the Protocol: in ``dsip run``
it is ``DiffusionLowLevelPlanner`` over the guided diffusion sampler (``planner_node.sampling``);
the unit tests use a small deterministic double.

Disk constraints are padded per row: ``disks[b, k] = (cx, cy, rho, h_start, h_end)`` with
``disk_mask[b, k]`` telling which are real (eq. 21 of the seed: keep the trajectory point out of
the disk of radius rho around c for the time indices h_start..h_end).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

DISK_FIELDS = 5  # cx, cy, rho, h_start, h_end


class LowLevelError(RuntimeError):
    """The low-level planner could not produce trajectories for a batch."""


def _readonly(arr: np.ndarray | None, dtype=float) -> np.ndarray | None:
    if arr is None:
        return None
    out = np.array(arr, dtype=dtype)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class PlanningBatch:
    """One batched low-level query: B rows, one vehicle each (a vehicle may appear in several rows)."""

    vehicle_ids: tuple[str, ...]
    start_xy_m: np.ndarray          # (B, 2)
    start_heading_rad: np.ndarray   # (B,)
    start_speed_mps: np.ndarray     # (B,)
    goal_xy_m: np.ndarray           # (B, 2)
    reference_xy_m: np.ndarray      # (B, P, 2) reference path points ahead of the vehicle
    disks: np.ndarray               # (B, K, 5)
    disk_mask: np.ndarray           # (B, K) bool
    num_points: int                 # T: points per output trajectory, including point 0
    time_step_s: float
    speed_limit_mps: np.ndarray     # (B,)
    warm_start_xy_m: np.ndarray | None = None   # (B, T, 2) or None
    warm_mask: np.ndarray | None = None         # (B,) bool: rows whose warm start is valid
    seed: int = 0

    def __post_init__(self) -> None:
        b = len(self.vehicle_ids)
        for name, dtype in (("start_xy_m", float), ("start_heading_rad", float), ("start_speed_mps", float),
                            ("goal_xy_m", float), ("reference_xy_m", float), ("disks", float),
                            ("disk_mask", bool), ("speed_limit_mps", float), ("warm_start_xy_m", float),
                            ("warm_mask", bool)):
            object.__setattr__(self, name, _readonly(getattr(self, name), dtype))
        shapes = {
            "start_xy_m": (b, 2), "start_heading_rad": (b,), "start_speed_mps": (b,), "goal_xy_m": (b, 2),
            "speed_limit_mps": (b,),
        }
        for name, shape in shapes.items():
            if getattr(self, name).shape != shape:
                raise ValueError(
                    f"PlanningBatch.{name} must have shape {shape}, got {getattr(self, name).shape}"
                )
        ref = self.reference_xy_m
        if ref.ndim != 3 or ref.shape[0] != b or ref.shape[2] != 2:
            raise ValueError(f"PlanningBatch.reference_xy_m must be (B, P, 2), got {ref.shape}")
        if self.disks.ndim != 3 or self.disks.shape[0] != b or self.disks.shape[2] != DISK_FIELDS:
            raise ValueError(f"PlanningBatch.disks must be (B, K, 5), got {self.disks.shape}")
        if self.disk_mask.shape != self.disks.shape[:2]:
            raise ValueError(
                f"PlanningBatch.disk_mask must be {self.disks.shape[:2]}, got {self.disk_mask.shape}"
            )
        if self.num_points < 2 or self.time_step_s <= 0:
            raise ValueError(
                f"need num_points >= 2 and time_step_s > 0, got {self.num_points}, {self.time_step_s}"
            )
        if (self.warm_start_xy_m is None) != (self.warm_mask is None):
            raise ValueError("warm_start_xy_m and warm_mask must be given together")
        if self.warm_start_xy_m is not None:
            if self.warm_start_xy_m.shape != (b, self.num_points, 2):
                raise ValueError(
                    f"PlanningBatch.warm_start_xy_m must be {(b, self.num_points, 2)}, "
                    f"got {self.warm_start_xy_m.shape}"
                )
            if self.warm_mask.shape != (b,):
                raise ValueError(f"PlanningBatch.warm_mask must be ({b},), got {self.warm_mask.shape}")

    @property
    def size(self) -> int:
        return len(self.vehicle_ids)


class LowLevelPlanner(Protocol):
    """Batched single-vehicle planner: one call plans every row of the batch."""

    def plan(self, batch: PlanningBatch) -> np.ndarray:
        """Return (B, T, 2) world-frame trajectories; row b starts at batch.start_xy_m[b]."""
        ...


def pad_disks(per_row: list[np.ndarray], max_disks: int) -> tuple[np.ndarray, np.ndarray]:
    """Stack per-row (k_b, 5) disk arrays into (B, K, 5) + mask, keeping the newest ``max_disks``."""
    if max_disks < 1:
        raise ValueError(f"max_disks must be >= 1, got {max_disks}")
    k = max(1, min(max_disks, max((len(d) for d in per_row), default=0)))
    disks = np.zeros((len(per_row), k, DISK_FIELDS))
    mask = np.zeros((len(per_row), k), dtype=bool)
    for b, rows in enumerate(per_row):
        if len(rows) == 0:
            continue
        rows = np.asarray(rows, dtype=float)[-k:]
        disks[b, : len(rows)] = rows
        mask[b, : len(rows)] = True
    return disks, mask


def resample_time(xy: np.ndarray, src_dt_s: float, dst_dt_s: float, num_points: int) -> np.ndarray:
    """Linearly resample (B, T, 2) trajectories from one time step to another (holding the last point)."""
    xy = np.asarray(xy, dtype=float)
    if abs(src_dt_s - dst_dt_s) < 1e-9 and xy.shape[1] >= num_points:
        return xy[:, :num_points].copy()
    src_t = np.arange(xy.shape[1]) * src_dt_s
    dst_t = np.minimum(np.arange(num_points) * dst_dt_s, src_t[-1])
    idx = np.clip(np.searchsorted(src_t, dst_t, side="right") - 1, 0, xy.shape[1] - 2)
    w = ((dst_t - src_t[idx]) / src_dt_s)[None, :, None]
    return xy[:, idx] * (1 - w) + xy[:, idx + 1] * w


class DiffusionLowLevelPlanner:
    """``LowLevelPlanner`` over the guided diffusion sampler (``planner_node.sampling``, issue 4).

    One ``plan(batch)`` = one ``TrajectorySampler.sample`` call for all rows (one forward pass per
    denoising step); the best sample of each row is returned, resampled to the batch's time step.
    Rows the sampler rejects as invalid come back as NaN (the query sends them to the fallback)
    instead of failing the whole batch.
    """

    def __init__(self, sampler) -> None:
        self.sampler = sampler

    @classmethod
    def create(cls, *, checkpoint: str = "", use_prior: bool = True, scheduler: str = "ddpm",
               num_steps: int = 5, warm_steps: int = 2, seed: int = 0, threads: int | None = 2,
               ) -> DiffusionLowLevelPlanner:
        """Load the checkpoint ("" = the shipped model) and build the sampler (imports torch)."""
        from planner_node.prior.checkpoint import load_default_prior, load_prior
        from planner_node.sampling import SamplerConfig, TrajectorySampler

        prior = load_prior(checkpoint) if checkpoint else load_default_prior()
        cfg = SamplerConfig(scheduler=scheduler, num_steps=num_steps, warm_steps=min(warm_steps, num_steps),
                            use_prior=use_prior, seed=seed, threads=threads)
        return cls(TrajectorySampler(prior, cfg))

    @property
    def horizon(self) -> int:
        return int(self.sampler.prior.spec.horizon)

    @property
    def dt_s(self) -> float:
        return float(self.sampler.prior.spec.dt_s)

    def plan(self, batch: PlanningBatch) -> np.ndarray:
        import torch

        from planner_node.sampling import InvalidQueryError, VehicleQuery, find_invalid

        h, dt = self.horizon, self.dt_s
        queries = []
        for b, vid in enumerate(batch.vehicle_ids):
            warm = None
            if batch.warm_start_xy_m is not None and batch.warm_mask[b]:
                warm = resample_time(batch.warm_start_xy_m[b:b + 1], batch.time_step_s, dt, h)[0]
            queries.append(VehicleQuery(
                vehicle_id=vid, start_xy_m=(float(batch.start_xy_m[b, 0]), float(batch.start_xy_m[b, 1])),
                heading_rad=float(batch.start_heading_rad[b]),
                speed_mps=max(0.0, float(batch.start_speed_mps[b])),
                goal_xy_m=(float(batch.goal_xy_m[b, 0]), float(batch.goal_xy_m[b, 1])),
                reference_path_xy_m=np.asarray(batch.reference_xy_m[b]), warm_xy_m=warm,
            ))
        out = np.full((batch.size, batch.num_points, 2), np.nan)
        all_disks = np.where(batch.disk_mask[..., None], batch.disks, 0.0)

        def sample(keep: list[int]):
            disks = all_disks[keep]
            gen = torch.Generator().manual_seed(int(batch.seed) % (2**63))
            return self.sampler.sample([queries[b] for b in keep], disks=disks if disks.shape[1] else None,
                                       generator=gen)

        # the sampler checks every query before it draws anything: only when one is invalid are
        # they all looked at here (find_invalid), and the invalid ones left out (NaN rows)
        keep = list(range(batch.size))
        if not keep:
            return out
        try:
            result = sample(keep)
        except InvalidQueryError:
            bad = {e.index for e in find_invalid(queries, h)}
            keep = [b for b in range(batch.size) if b not in bad]
            if not keep:
                return out
            result = sample(keep)
        out[keep] = resample_time(result.best_xy_m, result.dt_s, batch.time_step_s, batch.num_points)
        return out
