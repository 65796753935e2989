"""Guided, batched trajectory sampling: the planner-side loop that calls the model and the scheduler.

One call plans every vehicle of a query (B vehicles x S samples in ONE forward pass per denoising
step). Per vehicle the input is a :class:`VehicleQuery` (world frame): start position/heading/speed,
goal, the reference path ahead (``planner_node.prior.paths.reference_path``), optional collision
disks (``DiskConstraint``, time indices h of this query's horizon) and an optional warm start (the
previous plan, see :func:`shift_plan`). The loop, per denoising step m (eqs. 14-17)::

    x[:, 0] = start                                   # inpainting of the known start
    eps = model(x, t, cond)                           # lambda_p > 0 (use_prior); eps = 0 otherwise
    out = scheduler.step(eps, t, x, noise)            # mean mu^{m-1}, beta_{m-1}, prev = mu + sigma z
    mu_hat = mu - eta * beta * grad L(mu)             # eq. 17, L of eq. 12, in metres (start frame)
    x = mu_hat + (out.prev_sample - out.mean)

Guidance runs in the last ``guide_fraction`` of the steps (``guide_iters`` gradient steps each,
per-waypoint step clipped to ``max_guide_step_m``) and ``final_guide_iters`` more steps on the
result, with step size ``final_step`` (eta * beta for the last step is tiny). The gradient is taken
in metres, so every waypoint moves by the same metric step whatever its normalisation. The
explicit part of each guidance iteration (goal, lane and collision gradients, the step clipping)
runs in one compiled call (``planner_node.guide_kernel``) with torch's float32 arithmetic, so the
samples are those of the torch code (``compiled_guidance=False``), to the bit.

Warm start: the previous plan shifted to the current time (``VehicleQuery.warm_xy_m``) is encoded,
re-noised to the ``warm_steps``-th last timestep (eq. 13) and denoised in ``warm_steps`` steps.

Guidance only (``use_prior=False``, lambda_p = 0): no network at all. x starts from the same
Gaussian noise decoded to metres (normaliser mean + std * z, i.e. the prior's x_T seen in metres)
and ``guidance_only_iters`` plain gradient-descent steps of eq. 12 follow (step ``final_step``):
what the costs alone produce, with as many gradient evaluations as the learned path uses or more
(warm-started rows start from the shifted previous plan instead of noise).

Finally (``speed_limit_mps``, default 13.89 m/s), steps longer than v_max * dt are shortened and the
waypoints re-accumulated (a projection onto the speed limit; it only acts where a sample exceeds it).

Validation: non-finite starts, headings, speeds, goals, paths, disks or warm starts raise
:class:`InvalidQueryError` naming the vehicle (``find_invalid`` lists all of them so a caller can drop
them and plan the others); nothing is computed before validation, and rows never interact.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
import torch

from dsip_ros.types import DiskConstraint, Trajectory
from planner_node import guide_kernel
from planner_node.diffusion import make_scheduler
from planner_node.guidance import (
    DISK_FIELDS,
    GuidanceTerms,
    GuidanceWeights,
    disk_violations,
    nearest_vertex,
    total_cost,
    track_nearest_vertex,
    vertex_distances,
)
from planner_node.guide_kernel import COMPILED_HORIZON_MULTIPLE, guide_step
from planner_node.prior.checkpoint import Prior
from planner_node.prior.representation import build_condition


class InvalidQueryError(ValueError):
    """A vehicle's query holds NaN/inf or is malformed; ``vehicle_id`` and ``index`` name it."""

    def __init__(self, vehicle_id: str, index: int, reason: str) -> None:
        super().__init__(f"vehicle {vehicle_id!r} (batch index {index}): {reason}")
        self.vehicle_id = vehicle_id
        self.index = index
        self.reason = reason


@dataclass(frozen=True, eq=False)
class VehicleQuery:
    """One vehicle of a planning query, world frame (metres, REP-103 radians)."""

    vehicle_id: str
    start_xy_m: tuple[float, float]
    heading_rad: float
    speed_mps: float
    goal_xy_m: tuple[float, float]
    reference_path_xy_m: np.ndarray
    disks: tuple[DiskConstraint, ...] = ()
    warm_xy_m: np.ndarray | None = None  # (H, 2) previous plan at now + h * dt (see shift_plan)


@dataclass(frozen=True)
class SamplerConfig:
    scheduler: str = "ddpm"          # "ddpm" | "ddim"
    num_steps: int = 5               # denoising steps from noise
    max_timestep: int | None = 89    # first timestep from noise (None: M-1)
    min_timestep: int | None = 9     # last timestep (None: 0 / trailing spacing)
    warm_steps: int = 2              # denoising steps after re-noising a warm start
    samples_per_vehicle: int = 1
    ddim_eta: float = 0.0
    use_prior: bool = True           # False: lambda_p = 0, guidance only
    eta: float = 1.0                 # guidance step size of eq. 17
    guide_fraction: float = 0.6      # guide the last fraction of the denoising steps
    guide_iters: int = 1
    final_guide_iters: int = 10
    warm_final_guide_iters: int = 6  # warm-started rows start near a plan: fewer final iterations
    final_step: float = 0.2          # step size of the final guidance iterations
    max_guide_step_m: float = 2.0
    collision_margin_m: float = 0.25  # guidance pushes to rho + margin (soft costs settle inside otherwise)
    guidance_only_iters: int = 60
    weights: GuidanceWeights = field(default_factory=GuidanceWeights)
    lane_mode: str = "segments"
    lane_points: int = 48            # reference points per vehicle for the lane cost
    lane_back_m: float = 6.0         # lane points start this far behind the start
    clip_sample_range: float | None = 6.0
    speed_limit_mps: float | None = 13.89  # final projection: no step longer than v * dt (None: off)
    seed: int | None = 0             # None: nondeterministic noise
    threads: int | None = None       # torch.set_num_threads when set
    compiled_guidance: bool = True   # the explicit guidance step compiled (planner_node.guide_kernel,
    #                                  the same samples); False: torch only (the reference)

    def __post_init__(self) -> None:
        if self.scheduler not in ("ddim", "ddpm"):
            raise ValueError(f"scheduler must be 'ddim' or 'ddpm', got {self.scheduler!r}")
        for name in ("final_guide_iters", "warm_final_guide_iters"):
            if getattr(self, name) < 0:
                raise ValueError(f"SamplerConfig.{name} must be >= 0, got {getattr(self, name)}")
        for name in ("num_steps", "warm_steps", "samples_per_vehicle", "lane_points"):
            if getattr(self, name) < 1:
                raise ValueError(f"SamplerConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.warm_steps > self.num_steps:
            raise ValueError(f"warm_steps ({self.warm_steps}) must be <= num_steps ({self.num_steps})")
        if not 0.0 <= self.guide_fraction <= 1.0:
            raise ValueError(f"guide_fraction must be in [0, 1], got {self.guide_fraction}")
        for name in ("eta", "final_step", "max_guide_step_m", "collision_margin_m"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"SamplerConfig.{name} must be finite and >= 0, got {v}")
        v = self.speed_limit_mps
        if v is not None and not (v > 0 and math.isfinite(v)):
            raise ValueError(f"speed_limit_mps must be positive and finite or None, got {v}")
        if self.lane_mode not in ("segments", "points"):
            raise ValueError(f"lane_mode must be 'segments' or 'points', got {self.lane_mode!r}")


@dataclass(frozen=True, eq=False)
class SampleResult:
    """World-frame samples of one call; index b follows the query order. The eq. 12 costs are
    computed when first read: with one sample per vehicle (the planner's) there is nothing to
    choose."""

    vehicle_ids: tuple[str, ...]
    samples_xy_m: np.ndarray    # (B, S, H, 2)
    dt_s: float
    warm: np.ndarray            # (B,) bool, True where the vehicle was warm-started
    cost_of: Callable[[], np.ndarray] = field(repr=False)   # -> costs

    @cached_property
    def costs(self) -> np.ndarray:
        """(B, S) eq. 12 cost of each sample (start frame, metres), +1e6 a disk violated."""
        return self.cost_of()

    @cached_property
    def best_index(self) -> np.ndarray:
        """(B,) the least-cost sample of each vehicle."""
        if self.samples_xy_m.shape[1] == 1:
            return np.zeros(self.samples_xy_m.shape[0], dtype=np.intp)
        return np.argmin(self.costs, axis=1)

    @property
    def best_xy_m(self) -> np.ndarray:
        return self.samples_xy_m[np.arange(len(self.best_index)), self.best_index]


# --- helpers for callers ---------------------------------------------------------------------------


def shift_plan(previous: Trajectory, now_s: float, horizon: int, dt_s: float) -> np.ndarray:
    """The previous plan at now_s + h * dt_s (h = 0..horizon-1), linearly interpolated; extrapolated
    with the last segment's velocity beyond its end (and held at its first point before its start)."""
    pts = np.asarray(previous.points_xy_m, dtype=float)
    tk = previous.start_time_s + previous.time_step_s * np.arange(len(pts))
    tq = now_s + dt_s * np.arange(horizon)
    out = np.stack([np.interp(tq, tk, pts[:, 0]), np.interp(tq, tk, pts[:, 1])], axis=1)
    if len(pts) >= 2:
        vel = (pts[-1] - pts[-2]) / previous.time_step_s
        beyond = tq > tk[-1]
        out[beyond] = pts[-1] + (tq[beyond] - tk[-1])[:, None] * vel
    return out


def progress_goal(
    reference_path_xy_m: np.ndarray,
    start_xy_m: Sequence[float],
    speed_mps: float,
    horizon_s: float,
    *,
    target_speed_mps: float = 13.89,
    accel_mps2: float = 1.5,
    decel_mps2: float = 3.0,
) -> tuple[float, float]:
    """A reachable goal: the path point after ``horizon_s`` when the vehicle changes speed from
    ``speed_mps`` towards ``target_speed_mps`` at a constant ``accel_mps2``/``decel_mps2`` (set
    ``target_speed_mps`` = 0 for a stop). The start is projected onto the path first."""
    from planner_node.prior.paths import points_at_arc_lengths, project_onto_path

    path = np.asarray(reference_path_xy_m, dtype=float)
    s0, _ = project_onto_path(path, np.asarray(start_xy_m, dtype=float)[None])
    v0, v1 = max(0.0, float(speed_mps)), max(0.0, float(target_speed_mps))
    a = accel_mps2 if v1 >= v0 else decel_mps2
    t_change = min(horizon_s, abs(v1 - v0) / a) if a > 0 else 0.0
    v_end = v0 + math.copysign(a * t_change, v1 - v0)
    dist = 0.5 * (v0 + v_end) * t_change + v_end * (horizon_s - t_change)
    x, y = points_at_arc_lengths(path, np.array([s0[0] + dist]))[0]
    return float(x), float(y)


def pack_disks(disks_per_vehicle: Sequence[Sequence[DiskConstraint]], k_min: int = 0) -> np.ndarray:
    """(B, K, 5) padded array ``[cx, cy, rho, h_start, h_end]``; padding rows are zeros (rho = 0)."""
    k = max([k_min, *(len(d) for d in disks_per_vehicle)])
    out = np.zeros((len(disks_per_vehicle), k, DISK_FIELDS))
    for i, ds in enumerate(disks_per_vehicle):
        for j, d in enumerate(ds):
            out[i, j] = (d.center_xy_m[0], d.center_xy_m[1], d.radius_m, d.h_start, d.h_end)
    return out


def _finite(a) -> bool:
    return bool(np.all(np.isfinite(np.asarray(a, dtype=float))))


def _all_valid_fast(queries: Sequence[VehicleQuery], horizon: int) -> bool:
    """One vectorised pass over the whole batch; False means "look closer" (``find_invalid``)."""
    try:
        scal = np.array([(*q.start_xy_m, q.heading_rad, q.speed_mps, *q.goal_xy_m) for q in queries],
                        dtype=float)
        paths = [np.asarray(q.reference_path_xy_m, dtype=float) for q in queries]
        warms = [np.asarray(q.warm_xy_m, dtype=float) for q in queries if q.warm_xy_m is not None]
    except (TypeError, ValueError):
        return False
    if scal.ndim != 2 or scal.shape[1] != 6 or not np.isfinite(scal).all() or (scal[:, 3] < 0).any():
        return False
    if any(p.ndim != 2 or p.shape[1] != 2 or len(p) < 2 for p in paths):
        return False
    if len({p.shape for p in paths}) == 1:         # the planner's batches: one stacked pass
        stacked = np.stack(paths)
        if not np.isfinite(stacked).all() or (np.ptp(stacked, axis=1).max(axis=1) < 1e-6).any():
            return False
    elif (not np.isfinite(np.concatenate(paths)).all()
          or any(float(np.ptp(p, axis=0).max()) < 1e-6 for p in paths)):
        return False
    if any(w.shape != (horizon, 2) for w in warms) or (warms and not np.isfinite(np.stack(warms)).all()):
        return False
    return not any(q.disks for q in queries)  # disks: the detailed check


def find_invalid(queries: Sequence[VehicleQuery], horizon: int) -> list[InvalidQueryError]:
    """Every invalid query (empty list when all are fine)."""
    if _all_valid_fast(queries, horizon):
        return []
    bad = []
    for i, q in enumerate(queries):
        reason = None
        if not (_finite(q.start_xy_m) and np.shape(q.start_xy_m) == (2,)):
            reason = f"start {q.start_xy_m!r} is not a finite (x, y)"
        elif not math.isfinite(q.heading_rad):
            reason = f"heading {q.heading_rad!r} is not finite"
        elif not (math.isfinite(q.speed_mps) and q.speed_mps >= 0):
            reason = f"speed {q.speed_mps!r} is not a finite non-negative number"
        elif not (_finite(q.goal_xy_m) and np.shape(q.goal_xy_m) == (2,)):
            reason = f"goal {q.goal_xy_m!r} is not a finite (x, y)"
        else:
            path = np.asarray(q.reference_path_xy_m, dtype=float)
            if path.ndim != 2 or path.shape[1] != 2 or len(path) < 2:
                reason = f"reference path must be (N >= 2, 2), got shape {path.shape}"
            elif not _finite(path):
                reason = "reference path contains NaN or inf"
            elif float(np.ptp(path, axis=0).max()) < 1e-6:
                reason = "reference path has zero length"
            elif q.disks and not all(
                _finite([*d.center_xy_m, d.radius_m, d.h_start, d.h_end]) for d in q.disks
            ):
                reason = "a collision disk holds NaN or inf"
            elif q.warm_xy_m is not None:
                w = np.asarray(q.warm_xy_m, dtype=float)
                if w.shape != (horizon, 2):
                    reason = f"warm start must be ({horizon}, 2), got {w.shape}"
                elif not _finite(w):
                    reason = "warm start contains NaN or inf"
        if reason is not None:
            bad.append(InvalidQueryError(q.vehicle_id, i, reason))
    return bad


def limit_speed(x_m: torch.Tensor, max_step_m: float) -> torch.Tensor:
    """Shorten every waypoint step longer than ``max_step_m`` to that length (direction kept) and
    re-accumulate from waypoint 0: a feasibility projection onto the speed limit."""
    d = x_m[:, 1:] - x_m[:, :-1]
    n = d.norm(dim=-1, keepdim=True)
    d = d * (max_step_m / n.clamp_min(max_step_m))
    return torch.cat([x_m[:, :1], x_m[:, :1] + d.cumsum(dim=1)], dim=1)


# --- batched preparation ---------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Prepared:
    origin: torch.Tensor     # (B, 2) float64 world
    heading: torch.Tensor    # (B,)
    cond: torch.Tensor       # (B, C) float32
    terms: GuidanceTerms     # local frame metres, per vehicle
    warm_local: torch.Tensor | None  # (B, H, 2) local metres (rows without warm: zeros)
    warm_mask: np.ndarray    # (B,) bool


def _rotate(xy: torch.Tensor, c: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """Rotate by -heading (world delta -> local); c, s broadcast over xy[..., 0]."""
    return torch.stack([c * xy[..., 0] + s * xy[..., 1], -s * xy[..., 0] + c * xy[..., 1]], dim=-1)


def _prepare(
    prior: Prior, queries: Sequence[VehicleQuery], disks: np.ndarray | None, cfg: SamplerConfig
) -> _Prepared:
    spec = prior.spec
    b = len(queries)
    origin = torch.tensor(np.array([q.start_xy_m for q in queries], dtype=float))
    heading = torch.tensor([float(q.heading_rad) for q in queries], dtype=torch.float64)
    c, s = torch.cos(heading), torch.sin(heading)
    # pad the reference paths to a common vertex count (repeat the last vertex: zero-length segments)
    paths = [np.asarray(q.reference_path_xy_m, dtype=float) for q in queries]
    nv = max(len(p) for p in paths)
    padded = np.empty((b, nv, 2))
    for i, p in enumerate(paths):
        padded[i, : len(p)] = p
        padded[i, len(p):] = p[-1]
    path = _rotate(torch.tensor(padded) - origin[:, None], c[:, None], s[:, None])  # local frame
    seg = path[:, 1:] - path[:, :-1]
    seg_len = seg.norm(dim=-1)
    s_cum = torch.cat([torch.zeros(b, 1, dtype=path.dtype), seg_len.cumsum(1)], dim=1)  # (B, nv)
    # project the start (local origin) onto the path
    u = ((-path[:, :-1]) * seg).sum(-1) / (seg_len ** 2).clamp_min(1e-12)
    u = u.clamp(0, 1)
    foot = path[:, :-1] + u[..., None] * seg
    k = foot.norm(dim=-1).argmin(dim=1)
    rows = torch.arange(b)
    s0 = s_cum[rows, k] + u[rows, k] * seg_len[rows, k]
    total = s_cum[:, -1]

    def at(sq: torch.Tensor) -> torch.Tensor:
        """Local points at arc lengths sq (B, Q); straight extrapolation on the end segments."""
        real = seg_len > 1e-9
        # index of the segment: last real segment starting at or before sq, clipped to real ones
        idx = torch.searchsorted(s_cum[:, 1:].contiguous(), sq.contiguous(), right=False)
        idx = idx.clamp(0, nv - 2)
        first_real = real.float().argmax(dim=1)
        last_real = (nv - 2) - real.flip(1).float().argmax(dim=1)
        idx = torch.maximum(torch.minimum(idx, last_real[:, None]), first_real[:, None])
        a = torch.gather(path[:, :-1], 1, idx[..., None].expand(-1, -1, 2))
        d = torch.gather(seg, 1, idx[..., None].expand(-1, -1, 2))
        sl = torch.gather(seg_len, 1, idx).clamp_min(1e-9)
        st = torch.gather(s_cum, 1, idx)
        return a + ((sq - st) / sl)[..., None] * d

    ref = at(s0[:, None] + spec.ref_spacing_m * torch.arange(spec.n_ref, dtype=path.dtype)[None])
    reach = spec.v_max_mps * spec.dt_s * (spec.horizon - 1)
    frac = torch.linspace(0, 1, cfg.lane_points, dtype=path.dtype)[None]
    lane_s = (s0 - cfg.lane_back_m)[:, None] + frac * (cfg.lane_back_m + reach + 6.0)
    del total
    lane = at(lane_s)
    goal_w = torch.tensor(np.array([q.goal_xy_m for q in queries], dtype=float))
    goal = _rotate(goal_w - origin, c, s)
    v0 = np.array([q.speed_mps for q in queries], dtype=float)
    cond = torch.from_numpy(build_condition(v0, goal.numpy(), ref.numpy(), spec))
    disk_t = None
    if disks is not None and disks.shape[1] > 0:
        d = torch.tensor(disks, dtype=torch.float64).clone()
        d[..., :2] = _rotate(d[..., :2] - origin[:, None], c[:, None], s[:, None])
        disk_t = d
    warm_mask = np.array([q.warm_xy_m is not None for q in queries], dtype=bool)
    warm_local = None
    if warm_mask.any():
        w = np.zeros((b, spec.horizon, 2))
        for i, q in enumerate(queries):
            if q.warm_xy_m is not None:
                w[i] = q.warm_xy_m
        warm_local = _rotate(torch.tensor(w) - origin[:, None], c[:, None], s[:, None])
    f32 = torch.float32
    terms = GuidanceTerms(goal_xy=goal.to(f32), lane_xy=lane.to(f32),
                          disks=None if disk_t is None else disk_t.to(f32))
    return _Prepared(origin=origin, heading=heading, cond=cond, terms=terms,
                     warm_local=None if warm_local is None else warm_local.to(f32), warm_mask=warm_mask)


# --- the sampler -----------------------------------------------------------------------------------


class TrajectorySampler:
    """Guided sampling from a :class:`Prior`; see the module docstring. Not thread-safe."""

    def __init__(self, prior: Prior, config: SamplerConfig | None = None) -> None:
        self.prior = prior
        self.config = config or SamplerConfig()
        cfg = self.config
        kwargs = {"clip_sample_range": cfg.clip_sample_range}
        if cfg.scheduler == "ddim":
            kwargs["eta"] = cfg.ddim_eta
        self.scheduler = make_scheduler(cfg.scheduler, prior.schedule, **kwargs)
        if cfg.max_timestep is None and cfg.min_timestep is None:
            self.scheduler.set_timesteps(cfg.num_steps)
        else:
            top = prior.schedule.num_train_timesteps - 1  # bounds are clamped to the prior's schedule
            hi = top if cfg.max_timestep is None else min(cfg.max_timestep, top)
            lo = 0 if cfg.min_timestep is None else min(cfg.min_timestep, hi)
            self.scheduler.set_timesteps(cfg.num_steps, max_timestep=hi, min_timestep=lo)
        self._mean, self._std = prior.normaliser.torch()
        self._start_n = ((torch.zeros(2) - self._mean[0]) / self._std[0])
        self._prox_cache: dict[float, torch.Tensor] = {}
        if self.config.compiled_guidance:
            guide_kernel.warm_up()   # compile (or load) the guidance kernel now, not in a query

    # encode/decode between metres (start frame) and normalised model space
    def _enc(self, x_m: torch.Tensor) -> torch.Tensor:
        return (x_m - self._mean) / self._std

    def _dec(self, x_n: torch.Tensor) -> torch.Tensor:
        return x_n * self._std + self._mean

    def _smoothing_operator(self, step: float) -> torch.Tensor:
        """(H-1, H-1) inverse of (I + step * lambda_s * A) on waypoints 1..H-1 (waypoint 0 pinned at
        the origin), A = D2^T D2 the Hessian/2 of the smoothness cost: its proximal operator."""
        key = round(step, 9)
        op = self._prox_cache.get(key)
        if op is None:
            h = self.prior.spec.horizon
            d2 = torch.zeros(h - 2, h, dtype=torch.float64)
            idx = torch.arange(h - 2)
            d2[idx, idx] = 1.0
            d2[idx, idx + 1] = -2.0
            d2[idx, idx + 2] = 1.0
            a = (d2.T @ d2)[1:, 1:]
            eye = torch.eye(h - 1, dtype=torch.float64)
            op = torch.linalg.inv(eye + 2 * step * self.config.weights.smooth * a)
            op = op.to(torch.float32)
            self._prox_cache[key] = op
        return op

    def _guide(self, x_m: torch.Tensor, terms: GuidanceTerms, step: float, iters: int) -> torch.Tensor:
        """``iters`` proximal-gradient steps on eq. 12: explicit gradient step on goal, lane and
        collision (step capped at 1 / their Lipschitz bound), exact (implicit) step on smoothness."""
        cfg = self.config
        w = cfg.weights
        explicit = replace(w, smooth=0.0)
        step = min(step, 1.0 / max(explicit.lipschitz_bound(), 1e-9))
        if step <= 0 or iters <= 0:
            return x_m
        op = self._smoothing_operator(step) if w.smooth > 0 else None
        if terms.disks is not None and cfg.collision_margin_m > 0:
            d = terms.disks.clone()
            d[..., 2] = torch.where(d[..., 2] > 0, d[..., 2] + cfg.collision_margin_m, d[..., 2])
            terms = replace(terms, disks=d)
        if (cfg.compiled_guidance and cfg.lane_mode == "segments" and terms.goal_mask is None
                and x_m.dtype == torch.float32 and x_m.shape[1] % COMPILED_HORIZON_MULTIPLE == 0):
            return self._guide_compiled(x_m, terms, explicit, step, iters, op)
        lane_k = None
        for _ in range(iters):
            # the full nearest-point search once, then a local one: a waypoint moves by at most
            # max_guide_step_m per iteration, about one lane-point spacing
            lane_k = (nearest_vertex(x_m, terms.lane_xy) if lane_k is None
                      else track_nearest_vertex(x_m, terms.lane_xy, lane_k, window=2))
            _, g = total_cost(x_m, terms, explicit, lane_mode=cfg.lane_mode, lane_k=lane_k)
            delta = step * g
            norm = delta.norm(dim=-1, keepdim=True)
            delta = delta * (cfg.max_guide_step_m / norm.clamp_min(cfg.max_guide_step_m))
            x_m = x_m - delta
            x_m[:, 0] = 0.0
            if op is not None:
                x_m = torch.cat([x_m[:, :1], torch.einsum("ij,njc->nic", op, x_m[:, 1:])], dim=1)
        return x_m

    def _guide_compiled(self, x_m: torch.Tensor, terms: GuidanceTerms, explicit: GuidanceWeights,
                        step: float, iters: int, op: torch.Tensor | None) -> torch.Tensor:
        """``_guide``'s loop with its explicit step in one compiled call per iteration
        (``planner_node.guide_kernel``: the same float32 arithmetic, the same samples to the bit)."""
        f32 = np.float32
        x = np.array(x_m.numpy(), dtype=f32, order="C")                      # a copy: x_m is kept
        # guidance.nearest_vertex, its argmin compiled (the same indices)
        k = guide_kernel.argmin_last(np.ascontiguousarray(vertex_distances(x_m, terms.lane_xy).numpy()))
        goal = np.ascontiguousarray(terms.goal_xy.numpy(), dtype=f32)
        lane = np.ascontiguousarray(terms.lane_xy.numpy(), dtype=f32)
        use_disks = terms.disks is not None and explicit.collision != 0
        disks = (np.ascontiguousarray(terms.disks.numpy(), dtype=f32) if use_disks
                 else np.zeros((x.shape[0], 0, DISK_FIELDS), dtype=f32))
        args = (f32(explicit.goal), f32(explicit.lane), f32(explicit.collision), f32(step),
                f32(self.config.max_guide_step_m))
        for it in range(iters):
            guide_step(x, goal, lane, k, it > 0, disks, use_disks, *args)
            if op is not None:
                t = torch.from_numpy(x)
                x = torch.cat([t[:, :1], torch.einsum("ij,njc->nic", op, t[:, 1:])], dim=1).numpy()
        return torch.from_numpy(x)

    def _denoise(self, x: torch.Tensor, timesteps: list[int], cond: torch.Tensor, terms: GuidanceTerms,
                 gen: torch.Generator | None) -> torch.Tensor:
        cfg = self.config
        n_guided = math.ceil(cfg.guide_fraction * len(timesteps))
        model = self.prior.model
        for i, t in enumerate(timesteps):
            x[:, 0] = self._start_n
            eps = model(x, torch.full((x.shape[0],), t, dtype=torch.long), cond)
            noise = None
            if self.scheduler.previous_timestep(t) >= 0:
                noise = torch.randn(x.shape, generator=gen)
            out = self.scheduler.step(eps, t, x, noise=noise)
            mean = out.mean
            if i >= len(timesteps) - n_guided and cfg.guide_iters > 0:
                mean_m = self._guide(self._dec(mean), terms, cfg.eta * out.beta, cfg.guide_iters)
                mean = self._enc(mean_m)
            x = mean + (out.prev_sample - out.mean)
        x[:, 0] = self._start_n
        return x

    @torch.inference_mode()
    def sample(self, queries: Sequence[VehicleQuery], *, disks: np.ndarray | None = None,
               generator: torch.Generator | None = None) -> SampleResult:
        """Plan every query in one batched call. ``disks`` (B, K, 5) world frame overrides the
        queries' ``disks`` (use :func:`pack_disks`); rows with rho <= 0 are padding."""
        cfg = self.config
        spec = self.prior.spec
        if len(queries) == 0:
            raise ValueError("sample() needs at least one vehicle query")
        bad = find_invalid(queries, spec.horizon)
        if bad:
            raise bad[0]
        if disks is None:
            disks = pack_disks([q.disks for q in queries]) if any(q.disks for q in queries) else None
        else:
            disks = np.asarray(disks, dtype=float)
            if disks.ndim != 3 or disks.shape[0] != len(queries) or disks.shape[2] != DISK_FIELDS:
                raise ValueError(f"disks must be (B={len(queries)}, K, {DISK_FIELDS}), got {disks.shape}")
            finite = np.isfinite(disks).all(axis=(1, 2))
            if not finite.all():
                i = int(np.argmin(finite))          # the first such query
                raise InvalidQueryError(queries[i].vehicle_id, i, "a collision disk holds NaN or inf")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        gen = generator
        if gen is None and cfg.seed is not None:
            gen = torch.Generator().manual_seed(cfg.seed)
        prep = _prepare(self.prior, queries, disks, cfg)
        b, s_per, h = len(queries), cfg.samples_per_vehicle, spec.horizon
        rep = torch.arange(b).repeat_interleave(s_per)          # row -> vehicle
        cond = prep.cond[rep]
        terms = prep.terms.select(rep)
        noise0 = torch.randn((b * s_per, h, 2), generator=gen)
        out_m = torch.empty((b * s_per, h, 2))
        warm_rows = torch.from_numpy(prep.warm_mask[rep.numpy()])
        if not cfg.use_prior:
            x_m = self._dec(noise0)
            if prep.warm_local is not None:  # warm rows start from the previous plan instead
                x_m[warm_rows] = prep.warm_local[rep[warm_rows]]
            x_m[:, 0] = 0.0
            out_m = self._guide(x_m, terms, cfg.final_step, cfg.guidance_only_iters)
        else:
            cold = torch.nonzero(~warm_rows).flatten()
            warm = torch.nonzero(warm_rows).flatten()
            if len(cold):
                x = self._denoise(noise0[cold].clone(), list(self.scheduler.timesteps), cond[cold],
                                  terms.select(cold), gen)
                out_m[cold] = self._dec(x)
            if len(warm):
                ts = list(self.scheduler.timesteps)[-cfg.warm_steps:]
                x0 = self._enc(prep.warm_local[rep[warm]])
                x = self.scheduler.add_noise(x0, noise0[warm], ts[0])
                x = self._denoise(x, ts, cond[warm], terms.select(warm), gen)
                out_m[warm] = self._dec(x)
            out_m[:, 0] = 0.0
            for rows, iters in ((cold, cfg.final_guide_iters), (warm, cfg.warm_final_guide_iters)):
                if len(rows) and iters:
                    out_m[rows] = self._guide(out_m[rows], terms.select(rows), cfg.final_step, iters)
        if cfg.speed_limit_mps is not None:
            out_m = limit_speed(out_m, cfg.speed_limit_mps * spec.dt_s)

        def cost_of() -> np.ndarray:
            costs, _ = total_cost(out_m, terms, cfg.weights, lane_mode=cfg.lane_mode)
            if terms.disks is not None:  # prefer collision-free samples
                costs = costs + 1e6 * disk_violations(out_m, terms.disks).to(costs.dtype)
            return costs.reshape(b, s_per).numpy().astype(float)

        local = out_m.double().reshape(b, s_per, h, 2)
        c = torch.cos(prep.heading)[:, None, None]
        s = torch.sin(prep.heading)[:, None, None]
        world = torch.stack([c * local[..., 0] - s * local[..., 1],
                             s * local[..., 0] + c * local[..., 1]], -1)
        world = world + prep.origin[:, None, None, :]
        return SampleResult(vehicle_ids=tuple(q.vehicle_id for q in queries), samples_xy_m=world.numpy(),
                            dt_s=spec.dt_s, warm=prep.warm_mask.copy(), cost_of=cost_of)
