"""Costs of eq. 12 with vectorised analytic gradients (no autograd), batched over trajectories.

All functions take trajectories ``x`` of shape (N, H, 2) in metres (any common frame: the sampler
uses each vehicle's start frame) and return ``(cost (N,), grad (N, H, 2))``:

- ``goal_cost``: ||x_{H-1} - g||^2 (``goal_mask`` (N,) switches it per row).
- ``lane_cost`` (eq. 19): sum_h d^2(x_h, P) with d the distance to the nearest lane reference point
  (``mode="points"``, as the seed writes it) or to the nearest point of the polyline through the
  reference points (``mode="segments"``, the default: the same as "points" for dense points, without
  pulling waypoints along the lane towards discrete points). ``lane_xy`` is (N, P, 2).
- ``smooth_cost``: sum_h ||x_{h+1} - 2 x_h + x_{h-1}||^2 (second differences, i.e. acceleration).
- ``collision_cost`` (eq. 21): sum_b sum_{h in H_b} [rho_b - ||x_h - c_b||]_+^2 with disks (N, K, 5)
  rows ``[cx, cy, rho, h_start, h_end]`` (inclusive time-index window); padding rows have rho <= 0.
- ``total_cost(x, terms, weights)``: lambda-weighted sum (eq. 12).

Gradients are exact almost everywhere (the nearest-point/segment choice and the hinge are piecewise).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

DISK_FIELDS = 5  # cx, cy, rho, h_start, h_end


@dataclass(frozen=True)
class GuidanceWeights:
    """lambda_g, lambda_l, lambda_s, lambda_c of eq. 12."""

    goal: float = 1.0
    lane: float = 1.0
    smooth: float = 2.0
    collision: float = 4.0

    def __post_init__(self) -> None:
        for name in ("goal", "lane", "smooth", "collision"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"guidance weight {name} must be finite and >= 0, got {v}")

    def lipschitz_bound(self, horizon: int = 64) -> float:
        """Upper bound of the Hessian norm of the total cost (hinge/min pieces taken as quadratics)."""
        return 2 * self.goal + 2 * self.lane + 32 * self.smooth + 2 * self.collision


@dataclass(frozen=True, eq=False)
class GuidanceTerms:
    """Per-row data of the costs (torch tensors on one device/dtype)."""

    goal_xy: torch.Tensor           # (N, 2)
    lane_xy: torch.Tensor           # (N, P, 2)
    disks: torch.Tensor | None = None   # (N, K, 5)
    goal_mask: torch.Tensor | None = None  # (N,) 1 = goal cost on

    def select(self, rows: torch.Tensor) -> GuidanceTerms:
        return GuidanceTerms(
            goal_xy=self.goal_xy[rows], lane_xy=self.lane_xy[rows],
            disks=None if self.disks is None else self.disks[rows],
            goal_mask=None if self.goal_mask is None else self.goal_mask[rows],
        )


def goal_cost(x: torch.Tensor, goal_xy: torch.Tensor, goal_mask: torch.Tensor | None = None):
    d = x[:, -1] - goal_xy
    cost = (d * d).sum(-1)
    grad = torch.zeros_like(x)
    grad[:, -1] = 2 * d
    if goal_mask is not None:
        cost = cost * goal_mask
        grad = grad * goal_mask[:, None, None]
    return cost, grad


def vertex_distances(x: torch.Tensor, lane_xy: torch.Tensor) -> torch.Tensor:
    """(N, H, P) squared distance of each waypoint to each lane point, less the waypoint's own
    squared norm (the same for every lane point, so the nearest is the same), via one batched
    matmul (no (N, H, P, 2) temporaries)."""
    sq = lane_xy[..., 0] * lane_xy[..., 0] + lane_xy[..., 1] * lane_xy[..., 1]
    return torch.baddbmm(sq[:, None, :], x, lane_xy.transpose(1, 2), alpha=-2.0)


def nearest_vertex(x: torch.Tensor, lane_xy: torch.Tensor) -> torch.Tensor:
    """(N, H) index of the nearest lane point (the first of equals)."""
    return vertex_distances(x, lane_xy).argmin(dim=2)


def track_nearest_vertex(x: torch.Tensor, lane_xy: torch.Tensor, k: torch.Tensor,
                         window: int = 2) -> torch.Tensor:
    """(N, H) nearest lane point among ``k - window .. k + window``: the nearest vertex of waypoints
    that moved by less than the lane point spacing since ``k`` was found (the guidance iterations)."""
    p_last = lane_xy.shape[1] - 1
    cand = (k[..., None] + torch.arange(-window, window + 1, device=k.device)).clamp(0, p_last)  # (N, H, C)
    n, h, c = cand.shape
    pts = torch.gather(lane_xy, 1, cand.reshape(n, h * c, 1).expand(-1, -1, 2)).reshape(n, h, c, 2)
    d = pts - x[:, :, None, :]
    best = (d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1]).argmin(dim=2, keepdim=True)
    return torch.gather(cand, 2, best)[..., 0]


def _gather_points(lane_xy: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    return torch.gather(lane_xy, 1, k[..., None].expand(-1, -1, 2))


def _foot(x: torch.Tensor, a: torch.Tensor, b: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest point of segment a-b to x and its squared distance (explicit 2-D arithmetic)."""
    sx, sy = b[..., 0] - a[..., 0], b[..., 1] - a[..., 1]
    rx, ry = x[..., 0] - a[..., 0], x[..., 1] - a[..., 1]
    u = ((rx * sx + ry * sy) / (sx * sx + sy * sy).clamp_min(1e-9)).clamp(0.0, 1.0)
    fx, fy = a[..., 0] + u * sx, a[..., 1] + u * sy
    dx, dy = x[..., 0] - fx, x[..., 1] - fy
    return torch.stack([fx, fy], dim=-1), dx * dx + dy * dy


def lane_cost(x: torch.Tensor, lane_xy: torch.Tensor, mode: str = "segments", k: torch.Tensor | None = None):
    """``k``: the (N, H) nearest lane-point index when the caller already knows it."""
    if k is None:
        k = nearest_vertex(x, lane_xy)                              # (N, H)
    if mode == "points":
        nearest = _gather_points(lane_xy, k)
    elif mode == "segments":
        # the nearest polyline point lies on a segment next to the nearest vertex (dense, smooth lanes)
        p_last = lane_xy.shape[1] - 1
        pk = _gather_points(lane_xy, k)
        prev = _gather_points(lane_xy, (k - 1).clamp(0, p_last))
        nxt = _gather_points(lane_xy, (k + 1).clamp(0, p_last))
        f1, d1 = _foot(x, prev, pk)
        f2, d2 = _foot(x, pk, nxt)
        nearest = torch.where((d2 < d1)[..., None], f2, f1)
    else:
        raise ValueError(f"lane cost mode must be 'segments' or 'points', got {mode!r}")
    d = x - nearest
    return (d * d).sum((-1, -2)), 2 * d


def lane_distance(x: torch.Tensor, lane_xy: torch.Tensor) -> torch.Tensor:
    """(N, H) distance of each waypoint to the polyline through ``lane_xy`` (for metrics)."""
    _, grad = lane_cost(x, lane_xy, "segments")
    return 0.5 * grad.norm(dim=-1)


def smooth_cost(x: torch.Tensor):
    a = x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]
    grad = torch.zeros_like(x)
    grad[:, 2:] += 2 * a
    grad[:, 1:-1] -= 4 * a
    grad[:, :-2] += 2 * a
    return (a * a).sum((-1, -2)), grad


def _active(x: torch.Tensor, disks: torch.Tensor) -> torch.Tensor:
    """(N, K, H) mask: disk k of row n is active at waypoint h (inside its window, rho > 0)."""
    h = torch.arange(x.shape[1], device=x.device, dtype=x.dtype)[None, None, :]
    return (h >= disks[..., 3:4]) & (h <= disks[..., 4:5]) & (disks[..., 2:3] > 0)


def collision_cost(x: torch.Tensor, disks: torch.Tensor):
    if disks is None or disks.shape[1] == 0:
        return x.new_zeros(x.shape[0]), torch.zeros_like(x)
    c = disks[..., :2]                                              # (N, K, 2)
    rho = disks[..., 2]
    active = _active(x, disks)
    diff = x[:, None] - c[:, :, None]                               # (N, K, H, 2)
    dist = diff.norm(dim=-1).clamp_min(1e-6)
    pen = (rho[..., None] - dist).clamp_min(0.0) * active
    cost = (pen * pen).sum((-1, -2))
    grad = (-2 * pen / dist)[..., None] * diff
    return cost, grad.sum(1)


def disk_violations(x: torch.Tensor, disks: torch.Tensor | None, tolerance_m: float = 0.0) -> torch.Tensor:
    """(N,) number of (disk, waypoint) pairs inside an active disk by more than ``tolerance_m``."""
    if disks is None or disks.shape[1] == 0:
        return torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
    active = _active(x, disks)
    dist = (x[:, None] - disks[..., None, :2]).norm(dim=-1)
    return ((dist < disks[..., 2:3] - tolerance_m) & active).sum((-1, -2))


def total_cost(
    x: torch.Tensor, terms: GuidanceTerms, weights: GuidanceWeights, *, lane_mode: str = "segments",
    lane_k: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 12: lambda_g L_goal + lambda_l L_lane + lambda_s L_smooth + lambda_c L_col, and its gradient.
    ``lane_k``: nearest lane-point indices already known (see :func:`track_nearest_vertex`)."""
    cost = x.new_zeros(x.shape[0])
    grad = torch.zeros_like(x)
    if weights.goal:
        c, g = goal_cost(x, terms.goal_xy, terms.goal_mask)
        cost += weights.goal * c
        grad += weights.goal * g
    if weights.lane:
        c, g = lane_cost(x, terms.lane_xy, lane_mode, lane_k)
        cost += weights.lane * c
        grad += weights.lane * g
    if weights.smooth:
        c, g = smooth_cost(x)
        cost += weights.smooth * c
        grad += weights.smooth * g
    if weights.collision and terms.disks is not None:
        c, g = collision_cost(x, terms.disks)
        cost += weights.collision * c
        grad += weights.collision * g
    return cost, grad
