"""Compiled inner loops of the car-following fallback (numba, no ROS): the profile, the blockers'
ceilings, the curve-speed envelope's passes, and the walk's car-following step fused in one call
(``follow_behind``).

The walk (``planner_node.safety.fallback.resolve``) tries a car-following profile for every
vehicle whose sample is not clear, a few hundred a query, each a dozen small array operations in
numpy. These kernels keep the formulas and the order of the numpy code they replaced (named in
their docstrings), so the plans are the same; they call the path kernels
(``planner_node.intake.paths``) and the conflict kernels
(``planner_node.coordination.conflict_kernels``), whose changes numba does not see in this
module's cache: ``numba_cache.drop_if_stale`` drops it when they happen.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planner_node import numba_cache
from planner_node.coordination import conflict_kernels
from planner_node.coordination.conflict_kernels import (
    _same_corners,
    against,
    body_disks,
    chunk_boxes,
    tractrix,
)
from planner_node.intake import paths
from planner_node.intake.paths import (
    _nearest_vertex_within,
    _project_at,
    _squared_norms,
    _vertex_groups,
    points_along_flat,
)

numba_cache.drop_if_stale(__file__, (paths.__file__, conflict_kernels.__file__))


@njit(cache=True)
def follow_profile(v0, v_lim, v_wish, has_wish, ceiling, dt, a, b, b_max, env_s, env_v, has_env):
    """``yielding.follow_profile``: (T,) arc length travelled, Gipps' safe speed against the
    ceiling within the acceleration, the limit and the curve envelope."""
    t_n = ceiling.shape[0]
    out = np.empty(t_n)
    out[0] = 0.0
    last = env_s.shape[0] - 1
    j = 0
    s = 0.0
    v = v0
    bd = b * dt / 2
    for k in range(t_n - 1):
        # b dt^2 / 8: the discrete stop's last partial step travels more than the continuous one
        g = ceiling[k + 1] - s - v * dt / 2 - b * dt * dt / 8
        v_safe = (-bd + math.sqrt(bd * bd + 2 * b * g)) if g > 0 else 0.0
        v_n = min(v + a * dt, v_lim, v_safe)
        if has_env:
            x = s + v * dt
            while j < last and env_s[j + 1] <= x:
                j += 1
            if j >= last or x <= env_s[j]:
                cap = env_v[min(j, last)]
            else:
                u = (x - env_s[j]) / (env_s[j + 1] - env_s[j])
                cap = env_v[j] + u * (env_v[j + 1] - env_v[j])
            v_n = min(v_n, max(cap, v - b * dt))
        if has_wish:
            v_n = min(v_n, v_wish[k + 1])
        v_n = max(v_n, v - b_max * dt, 0.0)
        s += (v + v_n) * dt / 2
        v = v_n
        out[k + 1] = s
    return out


@njit(cache=True)
def blocker_ceilings(coarse, cum, s_start, corners, heads, speeds, reach, aligned_cos, gap, buffer, decel):
    """``yielding.blocker_ceilings`` on the coarse path: (K, T) ceiling of each blocker at each
    step, the nearest of its corners within ``reach`` of the path and not behind the start, minus
    the gap and the buffer, plus a leader's stopping distance; inf where none."""
    k_n, t = corners.shape[0], corners.shape[1]
    out = np.empty((k_n, t))
    sq = _squared_norms(coarse)
    # A corner counts only where its projection's lateral distance is within ``reach``; then its
    # nearest vertex is within reach + half the longest segment (the nearer end of the segment
    # it projects on is), so only the vertex groups within that are searched, and a corner with
    # none is skipped. Where its lateral distance is beyond ``reach`` the result is unused either
    # way. (1 mm of slack keeps rounding on the side of searching.)
    box, longest = _vertex_groups(coarse)
    near = reach + 0.5 * longest + 1e-3
    for b in range(k_n):
        for k in range(t):
            if k > 0 and heads[b, k] == heads[b, k - 1] and speeds[b, k] == speeds[b, k - 1] \
                    and _same_corners(corners, b, k, k - 1):
                out[b, k] = out[b, k - 1]       # a standing blocker: the same inputs as the step before
                continue
            best, btx, bty = np.inf, 0.0, 0.0
            for c in range(4):
                x, y = corners[b, k, c, 0], corners[b, k, c, 1]
                kv = _nearest_vertex_within(coarse, sq, box, x, y, near)
                if kv < 0:
                    continue
                sc, lat, tx, ty = _project_at(coarse, cum, x, y, kv)
                if lat <= reach and sc >= s_start - 0.5 and sc < best:
                    best, btx, bty = sc, tx, ty
            if best == np.inf:
                out[b, k] = np.inf
                continue
            cos = btx * math.cos(heads[b, k]) + bty * math.sin(heads[b, k])
            along = max(speeds[b, k], 0.0) * cos if cos >= aligned_cos else 0.0
            out[b, k] = best - s_start - gap - buffer + along * along / (2 * decel)
    return out


@njit(cache=True)
def add_blockers(coarse, cum, s_start, corners_a, rows_a, corners_b, rows_b, dt, reach, aligned_cos,
                 gap, buffer, decel, floor):
    """The walk's car-following step (``fallback.resolve``'s ``try_follow``): the blockers' headings
    and speeds from their committed corners (rows ``rows_a`` of ``corners_a``, then ``rows_b`` of
    ``corners_b``), their ``blocker_ceilings``, folded into ``floor`` (T,), the smallest ceiling per
    step so far (updated in place); returns the effective ceiling of it (``_effective_ceiling``)."""
    t = floor.shape[0]
    k_n = rows_a.shape[0] + rows_b.shape[0]
    corners = np.empty((k_n, t, 4, 2))
    for b in range(k_n):
        if b < rows_a.shape[0]:
            corners[b] = corners_a[rows_a[b]]
        else:
            corners[b] = corners_b[rows_b[b - rows_a.shape[0]]]
    heads = np.empty((k_n, t))
    speeds = np.empty((k_n, t))
    for b in range(k_n):
        px, py = 0.0, 0.0
        for k in range(t):
            fx = 0.5 * (corners[b, k, 0, 0] + corners[b, k, 1, 0])
            fy = 0.5 * (corners[b, k, 0, 1] + corners[b, k, 1, 1])
            heads[b, k] = math.atan2(corners[b, k, 0, 1] - corners[b, k, 3, 1],
                                     corners[b, k, 0, 0] - corners[b, k, 3, 0])
            if k > 0:
                speeds[b, k] = math.hypot(fx - px, fy - py) / dt
            px, py = fx, fy
        speeds[b, 0] = speeds[b, 1] if t > 1 else 0.0
    ceil = blocker_ceilings(coarse, cum, s_start, corners, heads, speeds, reach, aligned_cos, gap,
                            buffer, decel)
    for b in range(k_n):
        for k in range(t):
            floor[k] = min(floor[k], ceil[b, k])
    return _effective_ceiling(floor)


@njit(cache=True)
def _effective_ceiling(floor):
    """The effective ceiling of one floor (T,): the smallest of it from each step on (the future
    bounds the present)."""
    out = np.empty(floor.shape[0])
    run = np.inf
    for k in range(floor.shape[0] - 1, -1, -1):
        run = min(run, floor[k])
        out[k] = run
    return out


@njit(cache=True)
def follow_behind(path, s0, coarse, coarse_cum, env_s, env_v, v0, v_lim, hold, start_x, start_y,
                  length, dt, accel, decel, decel_max, reach, aligned_cos, buffer, h0, trail, width, d, pad,
                  chunk,
                  c_cen, c_rad, c_cor, c_lo, c_hi, c_glo, c_ghi, k,
                  s_cen, s_rad, s_cor, s_lo, s_hi, s_glo, s_ghi, s_rows,
                  gap, clearance, tolerance, rounds):
    """``fallback.resolve``'s ``try_follow`` of one vehicle, fused: its car-following profile along
    ``path`` (``follow_profile`` under the ceiling, curve envelope ``env_s`` / ``env_v``), moved to
    start at (``start_x``, ``start_y``); its body (``tractrix``, ``body_disks``,
    ``chunk_boxes`` grown by radius + ``pad``), checked (``against``) against the first ``k``
    committed rows ``c_*`` and the uncommitted hardest stops ``s_*`` (rows ``s_rows``); until a
    profile is clear, the blockers it meets for the first time fold their ceilings into the floor
    (``add_blockers``; ``hold``: a line never to pass, inf for none), at most ``rounds`` times.
    The same kernels and formulas as the Python loop it replaces, in the same order. Returns
    (clear, xy (T, 2), centres, radii, corners, lo, hi of its body: one row)."""
    t = c_cen.shape[1]
    floor = np.full(t, np.inf)
    if np.isfinite(hold):
        floor[:] = hold
    ceiling = floor.copy()
    blockers = np.zeros(k, dtype=np.bool_)
    soft_seen = np.zeros(s_cen.shape[0], dtype=np.bool_)
    every = np.arange(k)
    wish = np.zeros(1)
    v = max(v0, 0.0)
    vl = max(v_lim, v)
    xy = np.empty((t, 2))
    cen = np.empty((1, t, d, 2))
    rad = np.empty(1)
    cor = np.empty((1, t, 4, 2))
    lo = np.empty((1, -(-t // chunk), 2))
    hi = np.empty_like(lo)
    for _ in range(rounds):
        s_rel = follow_profile(v, vl, wish, False, ceiling, dt, accel, decel, decel_max, env_s, env_v, True)
        pts = points_along_flat(path, s0 + s_rel)
        dx, dy = start_x - pts[0, 0], start_y - pts[0, 1]
        for j in range(t):
            xy[j, 0] = pts[j, 0] + dx
            xy[j, 1] = pts[j, 1] + dy
        row = xy.reshape((1, t, 2))
        heads = tractrix(row, np.full(1, h0), np.full(1, trail))
        cen, rad, cor = body_disks(row, heads, np.full(1, length), np.full(1, width), d)
        lo, hi = chunk_boxes(cen, rad + pad, chunk)
        hit = against(cen, rad, cor, lo, hi, c_cen, c_rad, c_cor, c_lo, c_hi, c_glo, c_ghi, every,
                      chunk, gap, clearance, tolerance)[0]
        s_hit = against(cen, rad, cor, lo, hi, s_cen, s_rad, s_cor, s_lo, s_hi, s_glo, s_ghi, s_rows,
                        chunk, gap, clearance, tolerance)[0]
        if not hit.any() and not s_hit.any():
            return True, xy, cen, rad, cor, lo, hi
        new = np.nonzero(hit & ~blockers)[0]
        s_new = s_rows[s_hit]
        s_new = s_new[~soft_seen[s_new]]
        if new.size == 0 and s_new.size == 0:
            break                       # the same blockers again: following cannot help
        blockers[new] = True
        soft_seen[s_new] = True
        ceiling = add_blockers(coarse, coarse_cum, s0, c_cor, new, s_cor, s_new, dt, reach, aligned_cos,
                               gap, buffer, decel, floor)
    return False, xy, cen, rad, cor, lo, hi


@njit(cache=True)
def brake_ahead(cap, cum, decel):
    """Backward pass of ``yielding.curve_speed_envelope``: each vertex's speed is at most what
    braking at ``decel`` over the arc length to the next vertex allows from there."""
    env = cap.copy()
    for i in range(env.shape[0] - 2, -1, -1):
        env[i] = min(env[i], math.sqrt(env[i + 1] ** 2 + 2 * decel * (cum[i + 1] - cum[i])))
    return env


@njit(cache=True)
def brake_ahead_rows(cap, cum, decel):
    """``brake_ahead`` of each row of (K, N) caps and arc lengths."""
    out = np.empty_like(cap)
    for r in range(cap.shape[0]):
        out[r] = brake_ahead(cap[r], cum[r], decel)
    return out


@njit(cache=True)
def unwrap_rows(p):
    """``np.unwrap(p, axis=-1)`` of (K, N) angles (period 2 pi) as numpy computes it: each step's
    difference taken into [-pi, pi) by numpy's float ``mod`` (``fmod``, then the divisor's sign),
    +pi where that gives -pi for a positive step, no correction where the step is below pi, the
    corrections summed left to right."""
    k_n, n = p.shape
    out = p.copy()
    period = 2.0 * math.pi
    high = period / 2.0
    low = -high
    for r in range(k_n):
        acc = 0.0
        for i in range(1, n):
            dd = p[r, i] - p[r, i - 1]
            mod = np.fmod(dd - low, period)     # numpy's mod for a positive divisor: fmod, then
            if mod < 0.0:                       # the divisor's sign, and +0 for a zero
                mod += period
            elif mod == 0.0:
                mod = 0.0
            ddmod = mod + low
            if ddmod == low and dd > 0.0:
                ddmod = high
            correct = ddmod - dd
            if abs(dd) < high:
                correct = 0.0
            acc += correct
            out[r, i] = p[r, i] + acc
    return out


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of this module (and those it calls)."""
    paths.warm_up()
    conflict_kernels.warm_up()
    t, d = 3, 2
    cen, rad, cor, box, _, whole, _ = conflict_kernels.zero_rows(1, t, d, 1)
    path = np.array([[0.0, 0.0], [1.0, 0.0]])
    cum = np.array([0.0, 1.0])
    follow_profile(0.0, 1.0, np.zeros(t), False, np.full(t, np.inf), 0.1, 2.6, 4.5, 6.0,
                   np.zeros(2), np.ones(2), False)
    brake_ahead(np.ones(2), cum, 2.0)
    brake_ahead_rows(np.ones((1, 2)), cum[None], 2.0)
    unwrap_rows(np.zeros((1, 3)))
    per_step = np.zeros((1, t))
    blocker_ceilings(path, cum, 0.0, cor, per_step, per_step, 1.0, 0.7, 1.6, 0.5, 4.5)
    rows = np.zeros(1, dtype=np.int64)
    add_blockers(path, cum, 0.0, cor, rows, cor, rows[:0], 0.1, 1.0, 0.7, 1.6, 0.5, 4.5, np.full(t, np.inf))
    follow_behind(path, 0.0, path, cum, cum, np.ones(2), 1.0, 2.0, np.inf, 0.0, 0.0, 4.5, 0.1, 2.6, 4.5, 6.0,
                  1.7, 0.7, 0.5, 0.0, 3.0, 1.8, d, 0.8, 3,
                  cen, rad, cor, box, box, whole, whole, 1, cen, rad, cor, box, box, whole, whole, rows,
                  1.6, 1.5, 0.02, 5)
