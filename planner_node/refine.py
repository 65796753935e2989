"""Sample refinement: a diffusion sample's progress along its path, made kinematically feasible.

The sampler's trajectories carry the prior's decision (how far the vehicle gets by every step:
cruise, slow down, yield, stop) but can jitter by tens of centimetres per waypoint, which reads as
accelerations far beyond a car's (|dv/dt| ~ 100 m/s^2 from 0.1 s differences) and would be counted
as abrupt decelerations when executed. ``refine`` keeps the decision and removes the jitter:

1. each waypoint is projected onto the vehicle's reference path (arc length s_h);
2. the per-step speeds of s_h are low-passed (0.9 s moving average) before anything is clipped:
   clipping raw jitter (against the asymmetric bounds, or by making s_h non-decreasing first)
   would bias the speed;
3. the per-step speeds ds/dt are passed forward through the acceleration bounds (SUMO's default
   +2.6 / -4.5 m/s^2, starting from the vehicle's current speed) and the speed limit;
4. the waypoints are placed on the path at the resulting arc lengths.

So a refined sample stays on its lane centerline (the seed's lane cost of eq. 19, made hard) and
follows the sample's own speed profile within the bounds. ``PlannerConfig.refine_samples`` turns it
off (raw samples are then executed only when they pass validation as they are).
"""

from __future__ import annotations

import numpy as np

from planner_node import kernels


def _cum(paths: np.ndarray) -> np.ndarray:
    seg = np.hypot(*np.diff(paths, axis=1).transpose(2, 0, 1))          # (n, P-1)
    return np.concatenate([np.zeros((paths.shape[0], 1)), np.cumsum(seg, axis=1)], axis=1)


def project_arc_length(paths: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """(n, T) arc length of the closest point of each path (n, P, 2) to each waypoint (n, T, 2)."""
    return kernels.project_arc_length(kernels.f64(paths), kernels.f64(xy))


def points_at(paths: np.ndarray, s: np.ndarray) -> np.ndarray:
    """(n, T, 2) points at arc lengths s (n, T) along paths (n, P, 2); straight past the end."""
    cum = _cum(paths)
    p = paths.shape[1]
    idx = np.clip((cum[:, None, :] <= s[:, :, None]).sum(axis=2) - 1, 0, p - 2)   # (n, T)
    c0 = np.take_along_axis(cum, idx, axis=1)
    c1 = np.take_along_axis(cum, idx + 1, axis=1)
    u = (s - c0) / np.maximum(c1 - c0, 1e-12)
    rows = np.arange(paths.shape[0])[:, None]
    p0, p1 = paths[rows, idx], paths[rows, idx + 1]
    return p0 + u[..., None] * (p1 - p0)


def _smooth(v: np.ndarray, window: int) -> np.ndarray:
    """Centred moving average along axis 1 (window shrinks at the ends)."""
    if window <= 1:
        return v
    half = window // 2
    c = np.concatenate([np.zeros((v.shape[0], 1)), np.cumsum(v, axis=1)], axis=1)
    k = np.arange(v.shape[1])
    lo = np.maximum(k - half, 0)
    hi = np.minimum(k + half + 1, v.shape[1])
    return (c[:, hi] - c[:, lo]) / (hi - lo)


def refine(xy: np.ndarray, paths: np.ndarray, v0_mps: np.ndarray, v_limit_mps: np.ndarray, dt_s: float,
           accel_mps2: float = 2.6, decel_mps2: float = 4.5, window: int = 9) -> np.ndarray:
    """Refined (n, T, 2) trajectories; rows with non-finite samples are returned unchanged (NaN)."""
    xy = np.asarray(xy, dtype=float)
    out = xy.copy()
    ok = np.isfinite(xy).all(axis=(1, 2))
    if not ok.any():
        return out
    x, pth = xy[ok], np.asarray(paths, dtype=float)[ok]
    s = project_arc_length(pth, x)
    s -= s[:, :1]
    # low-pass the progress before differentiating and before any clipping: clipping raw per-step
    # jitter against the asymmetric bounds (-4.5 / +2.6) would bias the speed down, and making the
    # raw progress non-decreasing first (as until session 3) biases it up (synthetic start from
    # rest at 1.5 m/s^2 with 0.15 m jitter: 0.20 m after 0.4 s against the true 0.12 m; now
    # 0.16 m); the forward pass below keeps the speeds >= 0
    v_raw = _smooth(np.diff(s, axis=1) / dt_s, window)                   # (m, T-1)
    v0 = np.maximum(np.asarray(v0_mps, dtype=float)[ok], 0.0)
    vmax = np.maximum(np.asarray(v_limit_mps, dtype=float)[ok], v0)
    v = np.empty_like(v_raw)
    prev = v0
    for k in range(v_raw.shape[1]):                                      # T = 64: cheap, exact bounds
        prev = np.clip(v_raw[:, k], np.maximum(prev - decel_mps2 * dt_s, 0.0),
                       np.minimum(prev + accel_mps2 * dt_s, vmax))
        v[:, k] = prev
    s_ref = np.concatenate([np.zeros((len(v), 1)), np.cumsum(v * dt_s, axis=1)], axis=1)
    refined = points_at(pth, s_ref)
    refined[:, 0] = x[:, 0]
    out[ok] = refined
    return out
