"""From bookings to the diffusion sampler and back: windows as conditioning, samples checked
against their windows, CBS disks as space-time boxes along a vehicle's own path.

The sampler (``planner_node.sampling``) draws a vehicle's progress s(t) along its reference path; the
executed trajectory is that progress placed on the path (lane projection), nothing else. Pure
numpy; no ROS.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner_node.windows.profiles import Profile

MIN_WINDOW_S = 1.0     # a window closer than this is conditioned at the horizon's end instead


@dataclass(frozen=True)
class Conditioning:
    """One vehicle's conditioning: be at progress ``s_w_m`` at ``t_w_s`` with speed ``v_w_mps``."""

    t_w_s: float
    s_w_m: float
    v_w_mps: float
    curve: tuple[float, float, float] | None    # (s0, s1, v cap) of the curve ahead, or None


def conditioning(profile: Profile, arrival_s: float, horizon_s: float, u0_m: float,
                 curve_u_m: tuple[float, float] | None, curve_v_mps: float) -> Conditioning:
    """The window point on ``profile`` (t = 0 now): its first-zone arrival ``arrival_s`` seconds from
    now when that lies inside the horizon, else the profile's state at the horizon's end."""
    t_w = arrival_s if MIN_WINDOW_S <= arrival_s <= horizon_s else horizon_s
    base = float(profile.u_at(0.0))
    s_w = max(float(profile.u_at(t_w)) - base, 0.0)
    v_w = max(float(profile.v_at(t_w)), 0.0)
    curve = None
    if curve_u_m is not None and u0_m < curve_u_m[1]:
        curve = (max(curve_u_m[0] - u0_m, 0.0), curve_u_m[1] - u0_m, float(curve_v_mps))
    return Conditioning(float(t_w), s_w, v_w, curve)


def progress_of(xy: np.ndarray) -> np.ndarray:
    """(n, T) progress along each trajectory from its first point (arc length of the polyline)."""
    d = np.hypot(*np.diff(np.asarray(xy, dtype=float), axis=1).transpose(2, 0, 1))
    return np.concatenate([np.zeros((len(d), 1)), np.cumsum(d, axis=1)], axis=1)


def first_time_at(s_m: np.ndarray, target_m: np.ndarray, dt_s: float) -> np.ndarray:
    """(n, Z) the first time each row of ``s_m`` (n, T), non-decreasing, reaches each target
    (n, Z), linearly interpolated; inf where it does not within the horizon."""
    s = np.asarray(s_m, dtype=float)
    tgt = np.asarray(target_m, dtype=float)
    n, t_len = s.shape
    out = np.full(tgt.shape, np.inf)
    for r in range(n):
        k = np.searchsorted(s[r], tgt[r], side="left")
        inside = k < t_len
        kk = np.clip(k, 1, t_len - 1)
        s0, s1 = s[r, kk - 1], s[r, kk]
        frac = np.where(s1 > s0, (tgt[r] - s0) / np.where(s1 > s0, s1 - s0, 1.0), 0.0)
        t = np.where(k == 0, 0.0, (kk - 1 + np.clip(frac, 0.0, 1.0)) * dt_s)
        out[r] = np.where(inside, t, np.inf)
    return out


def boxes_from_disks(path_xy_m: np.ndarray, disks: np.ndarray, dt_s: float,
                     spacing_m: float = 1.0) -> tuple[tuple[float, float, float, float], ...]:
    """CBS's disk constraints (k, 5: cx, cy, rho, h0, h1) on one vehicle as space-time boxes on its
    own path: during [h0 dt, h1 dt] its front must stay before the stretch of the path that comes
    within rho of the disk's centre (the vehicle yields there). Disks the path does not come near
    give no box. Consecutive disks of one constraint merge into one box over their span."""
    path = np.asarray(path_xy_m, dtype=float)
    d = np.asarray(disks, dtype=float).reshape(-1, 5)
    d = d[np.isfinite(d[:, 0]) & np.isfinite(d[:, 1]) & (d[:, 2] > 0)]
    if not len(d) or not len(path):
        return ()
    # (disks, path points): which points of the path come within each disk's radius
    near = np.hypot(path[None, :, 0] - d[:, :1], path[None, :, 1] - d[:, 1:2]) < d[:, 2:3]
    hit = near.any(axis=1)
    first = near.argmax(axis=1)
    last = near.shape[1] - 1 - near[:, ::-1].argmax(axis=1)
    out = [(float(h0) * dt_s, float(h1) * dt_s, float(lo) * spacing_m, float(hi + 1) * spacing_m)
           for h0, h1, lo, hi in zip(d[hit, 3], d[hit, 4], first[hit], last[hit], strict=True)]
    return tuple(_merge(out))


def _merge(boxes: list[tuple[float, float, float, float]]) -> list[tuple[float, float, float, float]]:
    """Boxes whose space overlaps and whose times touch become one (fewer guidance terms)."""
    merged: list[list[float]] = []
    for t0, t1, lo, hi in sorted(boxes, key=lambda b: (b[2], b[0])):
        for m in merged:
            if lo <= m[3] and m[2] <= hi and t0 <= m[1] + 0.15 and m[0] <= t1 + 0.15:
                m[0], m[1], m[2], m[3] = min(m[0], t0), max(m[1], t1), min(m[2], lo), max(m[3], hi)
                break
        else:
            merged.append([t0, t1, lo, hi])
    return [tuple(m) for m in merged]
