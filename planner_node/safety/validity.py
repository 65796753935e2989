"""Which sampled trajectories may be executed at all: finite, inside the map, near their lane path,
within the speed and acceleration bounds (anything failing goes to the walk's fallback profiles).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planner_node.numba_cache import f64


def valid_trajectories(xy: np.ndarray, paths_xy: np.ndarray, v0_mps: np.ndarray, v_limit_mps: np.ndarray,
                       bounds_m: tuple[float, float, float, float], *, map_margin_m: float,
                       max_speed_margin_mps: float, max_step_accel_mps2: float, max_accel_mps2: float,
                       max_lane_deviation_m: float, dt_s: float) -> np.ndarray:
    """(n,) bool: which trajectories ``xy`` (n, T, 2) are finite, inside ``bounds_m`` (min x, min y,
    max x, max y) widened by ``map_margin_m``, no faster than the limit plus ``max_speed_margin_mps``,
    within ``max_step_accel_mps2`` between steps and ``max_accel_mps2`` over 0.3 s, and within
    ``max_lane_deviation_m`` of their own path (``paths_xy`` (n, P, 2)) at every point; ``v0_mps``:
    each vehicle's speed now (the first step's acceleration is from it)."""
    min_x, min_y, max_x, max_y = bounds_m
    m = map_margin_m
    finite = np.isfinite(xy).all(axis=(1, 2))
    safe = np.where(np.isfinite(xy), xy, 0.0)
    inside = ((safe[..., 0] >= min_x - m) & (safe[..., 0] <= max_x + m)
              & (safe[..., 1] >= min_y - m) & (safe[..., 1] <= max_y + m)).all(axis=1)
    v = np.hypot(*np.diff(safe, axis=1).transpose(2, 0, 1)) / dt_s          # (n, T-1)
    v_full = np.concatenate([np.maximum(v0_mps, 0.0)[:, None], v], axis=1)
    speed_ok = (v <= np.asarray(v_limit_mps)[:, None] + max_speed_margin_mps).all(axis=1)
    # per step: strictly below the 9 m/s^2 an abrupt deceleration is counted at (the metric works
    # on per-step displacements); over 0.3 s windows: the configured bound (a few cm of sample
    # jitter per point would otherwise read as large per-step accelerations)
    step_ok = (np.abs(np.diff(v_full, axis=1)) / dt_s <= max_step_accel_mps2).all(axis=1)
    win = 3
    window_ok = (np.abs(v_full[:, win:] - v_full[:, :-win]) / (win * dt_s) <= max_accel_mps2).all(axis=1)
    # near its reference path: distance of every point to the nearest path point
    lane_ok = (nearest_vertex_distance(safe, f64(paths_xy)) <= max_lane_deviation_m).all(axis=1)
    return finite & inside & speed_ok & step_ok & window_ok & lane_ok


@njit(cache=True)
def nearest_vertex_distance(xy, paths):
    """(n, T) distance of each point of ``xy`` (n, T, 2) to the nearest vertex of its own path
    (``paths`` (n, P, 2)): the planner's lane-deviation check."""
    n, t, p_n = xy.shape[0], xy.shape[1], paths.shape[1]
    out = np.empty((n, t))
    for i in range(n):
        for k in range(t):
            best = np.inf
            for v in range(p_n):
                dx = xy[i, k, 0] - paths[i, v, 0]
                dy = xy[i, k, 1] - paths[i, v, 1]
                best = min(best, dx * dx + dy * dy)
            out[i, k] = math.sqrt(best)
    return out


def warm_up() -> None:
    """Compile (or load from the cache) this module's kernel."""
    nearest_vertex_distance(np.zeros((1, 3, 2)), np.zeros((1, 2, 2)))
