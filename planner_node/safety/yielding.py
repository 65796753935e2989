"""Yielding along the path: the fallback's car-following profile (numpy and numba, no ROS).

A vehicle whose diffusion sample conflicts with trajectories already committed (by vehicles of
higher priority) keeps its path and changes only its speed: ``follow_profile`` returns the fastest
progress s(t) along the path that stays behind every blocker. Blockers are the committed bodies
the vehicle runs into when it accelerates to the speed limit (``v_wish_mps`` can cap it further);
``blocker_ceilings`` turns their committed corners into a ceiling C(t) on the vehicle's front-bumper
arc length: the nearest blocker corner lying on the path (within half the vehicle's width plus the
footprint gap of its centreline), minus the gap and a buffer.

The forward pass is Gipps' safe speed against that ceiling: at every step the vehicle must be
able to stop at ``decel_mps2`` before E(t+1) = min over t' > t of [C(t') + the blocker's stopping
distance when it moves along the path] (the min over the future makes a crossing vehicle's window
a stop line until it has passed). Speeds stay within +``accel_mps2``, -``max_decel_mps2`` per
step and the speed limit. The result is only a candidate: the fallback checks it against
everything committed (exact footprints, all steps) before it is executed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner_node.intake import paths
from planner_node.numba_cache import f64
from planner_node.safety import follow_kernels


@dataclass(frozen=True)
class FollowLimits:
    accel_mps2: float = 2.6          # SUMO passenger default
    decel_mps2: float = 4.5          # braking the safe speed plans with (SUMO's default decel)
    max_decel_mps2: float = 6.0      # per-step floor (abrupt is >= 9; SUMO places cars a few cm off)
    buffer_m: float = 0.5            # spacing kept on top of the footprint gap
    aligned_cos: float = 0.7         # a blocker heading within ~45 deg of the path is a leader
    lateral_accel_mps2: float = 4.0  # curve speed cap sqrt(a_lat R), as in the prior's training data
    curve_decel_mps2: float = 2.0    # braking before a curve

    def __post_init__(self) -> None:
        for name in ("accel_mps2", "decel_mps2", "max_decel_mps2", "lateral_accel_mps2", "curve_decel_mps2"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"FollowLimits.{name} must be positive and finite, got {v}")
        if self.max_decel_mps2 > 9.0 or self.max_decel_mps2 < self.decel_mps2:
            raise ValueError("FollowLimits.max_decel_mps2 must be in [decel_mps2, 9] (abrupt is > 9 m/s^2)")
        if self.buffer_m < 0:
            raise ValueError(f"FollowLimits.buffer_m must be >= 0, got {self.buffer_m}")


def arc_lengths(path_xy: np.ndarray) -> np.ndarray:
    """(N,) arc length at each vertex of an (N, 2) polyline, 0 at the first (compiled: the walk
    asks for a few hundred a query; the same values as ``np.cumsum(np.hypot(...))``)."""
    path = np.asarray(path_xy)
    if path.ndim != 2 or path.shape[1] != 2:
        raise ValueError(f"arc_lengths needs an (N, 2) polyline, got shape {path.shape}")
    return paths.arc_lengths(f64(path))


def project(path_xy: np.ndarray, cum: np.ndarray,
            pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length, lateral distance and path tangent (unit) of the nearest path point of each point
    (nearest vertex first, then the better of its two segments: exact for paths sampled densely
    compared with their curvature, as the planner's 1 m reference paths are)."""
    shape = pts.shape[:-1]
    s, lat, tan = paths.project(f64(path_xy), f64(cum), f64(pts.reshape(-1, 2)))
    return s.reshape(shape), lat.reshape(shape), tan.reshape((*shape, 2))


def blocker_ceilings(path_xy: np.ndarray, s_start_m: float, corners: np.ndarray, headings_rad: np.ndarray,
                     speeds_mps: np.ndarray, half_width_m: float, gap_m: float,
                     limits: FollowLimits) -> np.ndarray:
    """(K, T) ceiling each blocker puts on the front bumper's arc length (relative to ``s_start_m``)
    at each step; ``inf`` where it is not on the path ahead.

    ``corners`` (K, T, 4, 2), ``headings_rad`` and ``speeds_mps`` (K, T): the blockers' committed
    bodies. A body counts where one of its corners lies within ``half_width_m + gap_m`` of the path
    and not behind the vehicle's front; a blocker moving along the path (heading within
    ``aligned_cos``) adds its stopping distance at ``decel_mps2`` (Gipps).
    """
    coarse = path_xy[::2] if len(path_xy) > 4 else path_xy             # 2 m vertices for the search
    f = f64
    return follow_kernels.blocker_ceilings(f(coarse), f(arc_lengths(coarse)), float(s_start_m), f(corners),
                                           f(headings_rad), f(speeds_mps), float(half_width_m + gap_m),
                                           float(limits.aligned_cos), float(gap_m), float(limits.buffer_m),
                                           float(limits.decel_mps2))


def curve_speed_envelope(path_xy: np.ndarray, s_start_m: float,
                         limits: FollowLimits) -> tuple[np.ndarray, np.ndarray]:
    """(arc lengths relative to ``s_start_m``, speed cap) along the path: sqrt(a_lat / curvature),
    reached by braking at ``curve_decel_mps2`` before the curve (the training data's rule)."""
    cum, cap = curve_speed_envelopes([path_xy], limits)[0]
    return cum - s_start_m, cap


def curve_speed_envelopes(paths_xy: Sequence[np.ndarray],
                          limits: FollowLimits) -> list[tuple[np.ndarray, np.ndarray]]:
    """``curve_speed_envelope`` of each (N_k, 2) path, relative to its first vertex: (arc lengths,
    speed cap) per path, in order. Paths of one length go through the array operations together
    (the walk asks for a few hundred a query; one by one, numpy's per-call overhead was about
    80 us a path at 8-lane MaxD)."""
    out: list[tuple[np.ndarray, np.ndarray] | None] = [None] * len(paths_xy)
    groups: dict[int, list[int]] = {}
    for i, path in enumerate(paths_xy):
        groups.setdefault(len(path), []).append(i)
    for idx in groups.values():
        rows = f64(np.stack([np.asarray(paths_xy[i], dtype=float) for i in idx]))
        if rows.ndim != 3 or rows.shape[2] != 2:
            raise ValueError(f"curve_speed_envelopes needs (N, 2) polylines, got shape {rows.shape[1:]}")
        cum, cap = _envelope_rows(rows, limits)
        for r, i in enumerate(idx):
            out[i] = (cum[r], cap[r])
    return out


def _envelope_rows(rows: np.ndarray, limits: FollowLimits) -> tuple[np.ndarray, np.ndarray]:
    """(K, N) arc lengths and speed caps of K paths of N vertices (K, N, 2)."""
    k_n, n = rows.shape[:2]
    cum = paths.arc_lengths_rows(rows)
    d = np.diff(rows, axis=1)
    # numpy's arctan2 (libm's differs in the last bit for a few per cent of angles), then
    # np.unwrap's arithmetic compiled (follow_kernels.unwrap_rows: the same values)
    heading = follow_kernels.unwrap_rows(np.ascontiguousarray(np.arctan2(d[..., 1], d[..., 0])))
    seg = np.maximum(np.diff(cum, axis=1), 1e-6)
    kappa = np.zeros((k_n, n))
    if n > 2:
        # turn over about 3 m of path (the 1 m polyline's vertices carry rounding kinks): the mean
        # of each vertex's turn and its neighbours' (zero beyond the ends), summed left to right
        # as np.convolve(turn, np.ones(3) / 3, "same") sums it
        turn = np.abs(np.diff(heading, axis=1)) / (0.5 * (seg[:, 1:] + seg[:, :-1]))
        w = 1.0 / 3.0
        padded = np.pad(turn, ((0, 0), (1, 1)))
        kappa[:, 1:-1] = (padded[:, :-2] * w + padded[:, 1:-1] * w) + padded[:, 2:] * w
    cap = np.sqrt(limits.lateral_accel_mps2 / np.maximum(kappa, 1e-9))
    # backward pass: the cap ahead bounds the speed here
    return cum, follow_kernels.brake_ahead_rows(f64(cap), cum, float(limits.curve_decel_mps2))


def follow_profile(v0_mps: float, v_limit_mps: float, v_wish_mps: np.ndarray | None, ceiling_m: np.ndarray,
                   dt_s: float, limits: FollowLimits,
                   envelope: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """(T,) arc length travelled from the start, the fastest progress that respects the ceiling
    (and the curve-speed ``envelope`` over arc length, when given)."""
    v = max(float(v0_mps), 0.0)
    env_s, env_v = (np.zeros(1), np.zeros(1)) if envelope is None else envelope
    wish = np.zeros(1) if v_wish_mps is None else f64(v_wish_mps)
    # s only grows, so one pointer walks the envelope (compiled: the walk calls this thousands of times)
    return follow_kernels.follow_profile(v, max(float(v_limit_mps), v), wish, v_wish_mps is not None,
                                         f64(ceiling_m), float(dt_s),
                                         float(limits.accel_mps2), float(limits.decel_mps2),
                                         float(limits.max_decel_mps2), f64(env_s), f64(env_v),
                                         envelope is not None)
