"""The fallback walk's common case in one compiled call (numba, no ROS).

``fallback.resolve`` walks the vehicles in priority order. Most of them (at 8-lane MaxD nearly
all: 4 of about 6800 visits in 15 recorded queries went further) are settled by one of two
choices: their own diffusion sample, when it is clear of everything committed before them, of
the uncommitted vehicles' hardest stops and of their leader's hardest stop; else their
car-following profile behind what they run into (``follow_kernels.follow_behind``). Done from
Python, each such visit was a dozen small kernel calls and as many numpy operations, whose
overhead was about half of the walk's time. ``walk`` makes the same checks with the same kernels,
in the same order and on the same arrays, for one vehicle after another, and commits them in
place; it stops at the first vehicle that needs anything else (the speed-profile ladder, a
promotion, a car-following profile that does not keep the leader), which the Python loop then
walks, and calls ``walk`` again after it. Here too: the walk's per-vehicle frames
(``path_frames``, ``end_arcs``, ``coarse_paths``) and the leader check's continuation
(``continuation``), which the Python loop calls as well.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planner_node import numba_cache
from planner_node.coordination import conflict_kernels
from planner_node.coordination.conflict_kernels import against, body_disks, chunk_boxes, tractrix
from planner_node.intake import paths
from planner_node.intake.paths import _project_one, _squared_norms, arc_lengths, points_along_flat, project
from planner_node.safety import follow_kernels
from planner_node.safety.follow_kernels import follow_behind

# numba does not see changes of the modules this one calls into in its cached code: drop it when
# they happen (the follow kernels call the other two as well)
numba_cache.drop_if_stale(__file__, (follow_kernels.__file__, conflict_kernels.__file__, paths.__file__))

CHOSEN_NONE = 0
CHOSEN_SAMPLE = 1
CHOSEN_FOLLOW = 2


@njit(cache=True)
def _soft_rows(done, protected, v):
    """``fallback.resolve``'s ``soft_rows``: indices into ``protected`` of the uncommitted
    vehicles but v, in order."""
    out = np.empty(protected.shape[0], dtype=np.int64)
    m = 0
    for i in range(protected.shape[0]):
        u = protected[i]
        if not done[u] and u != v:
            out[m] = i
            m += 1
    return out[:m]


@njit(cache=True)
def _put(rows, r, cen, rad, cor, lo, hi, i):
    """Row i of a body (centres, radii, corners, chunk lo / hi) into row r of ``rows`` (those
    five and the whole-horizon lo / hi, which are the chunks' min / max)."""
    r_cen, r_rad, r_cor, r_lo, r_hi, r_glo, r_ghi = rows
    r_cen[r] = cen[i]
    r_rad[r] = rad[i]
    r_cor[r] = cor[i]
    r_lo[r] = lo[i]
    r_hi[r] = hi[i]
    for ax in range(2):
        r_glo[r, ax] = lo[i, :, ax].min()
        r_ghi[r, ax] = hi[i, :, ax].max()


@njit(cache=True)
def _keeps_leader(v, xy, lead_of, done, xy_out, lc, lc_valid, frames, kk_re, d_hard, dt, heads0,
                  trails, lengths, widths, d, pad, chunk, gap, clearance, tolerance):
    """``fallback.resolve``'s ``keeps_leader``: (m,) bool, which rows of ``xy`` (m, T, 2) leave v
    able, at the next query, to stop behind its committed leader braking as hard as it can. The
    leader's continuation is kept in ``lc`` (valid while ``lc_valid``; a commitment clears it)."""
    m = xy.shape[0]
    u = lead_of[v]
    if u < 0 or not done[u]:
        return np.ones(m, dtype=np.bool_)
    p_flat, p_cum, p_starts = frames
    lc_cen, lc_rad, lc_cor, lc_lo, lc_hi, lc_glo, lc_ghi = lc
    if not lc_valid[u]:
        a, b = p_starts[u], p_starts[u + 1]
        cen, rad, cor, lo, hi = continuation(xy_out[u:u + 1], kk_re, p_flat[a:b], p_cum[a:b], d_hard, dt,
                                             heads0[u], trails[u], lengths[u], widths[u], d, pad, chunk)
        _put(lc, u, cen, rad, cor, lo, hi, 0)
        lc_valid[u] = True
    a, b = p_starts[v], p_starts[v + 1]
    cen, rad, cor, lo, hi = continuation(xy, kk_re, p_flat[a:b], p_cum[a:b], d_hard, dt, heads0[v], trails[v],
                                         lengths[v], widths[v], d, pad, chunk)
    rows = np.full(1, u, dtype=np.int64)
    hit = against(cen, rad, cor, lo, hi, lc_cen, lc_rad, lc_cor, lc_lo, lc_hi, lc_glo, lc_ghi, rows, chunk,
                  gap, clearance, tolerance)
    return ~hit[:, 0]


@njit(cache=True)
def walk(order, pos, n_obs, cand_xy, cand, sample_barred, pair, store, owner, is_sample,
         xy_out, source, unresolved, done, frames, env, coarse, s0s, v0, v_lim, holds, lengths, widths,
         heads0, trails, soft, soft_on, protected, lead_of, lc, lc_valid, follow_params, geometry):
    """Walk ``order`` from ``pos`` while each vehicle is settled by its sample or its car-following
    profile (``fallback.resolve``'s loop body, those two branches), committing each in place;
    returns the position of the first vehicle that is not (``len(order)`` when all are).

    ``cand``: the candidates' (centres, radii, corners, chunk lo, chunk hi); ``sample_barred``:
    candidate invalid, against an obstacle or past its hold line;
    ``store``: the committed rows' (centres, radii, corners, lo, hi, whole lo, whole hi);
    ``frames``: the reference paths stacked (points, arc lengths, row starts per vehicle), with
    ``env`` (arc lengths from the start, speed caps, starts) and ``coarse`` (points, arc lengths,
    starts) alike; ``soft``: the uncommitted vehicles' hardest stops as ``store``; ``lc``: the
    leaders' continuations as ``store``; ``follow_params``: (dt, accel, decel, max decel,
    aligned cos, buffer, gap, clearance, tolerance, hardest deceleration, pad); ``geometry``:
    (disks per vehicle, chunk steps, follow rounds, replan steps, the source codes of a sample
    and of a car-following profile)."""
    dt, accel, decel, decel_max, aligned_cos, buffer, gap, clearance, tolerance, d_hard, pad = follow_params
    d, chunk, rounds, kk_re, src_sample, src_follow = geometry
    c_cen, c_rad, c_cor, c_lo, c_hi, c_glo, c_ghi = store
    a_cen, a_rad, a_cor, a_lo, a_hi = cand
    s_cen, s_rad, s_cor, s_lo, s_hi, s_glo, s_ghi = soft
    p_flat, p_starts = frames[0], frames[2]
    env_s, env_v, e_starts = env
    c_flat, c_cum, c_starts = coarse
    t = cand_xy.shape[1]
    no_rows = np.zeros(0, dtype=np.int64)
    while pos < order.shape[0]:
        v = order[pos]
        k = n_obs + pos
        unresolved[v] = False
        chosen = CHOSEN_NONE
        pa, pb = p_starts[v], p_starts[v + 1]
        ea, eb = e_starts[v], e_starts[v + 1]
        ca, cb = c_starts[v], c_starts[v + 1]
        if not sample_barred[v]:
            clear = True
            n_yield = 0
            for r in range(n_obs, k):
                if is_sample[r]:
                    if pair[v, owner[r]]:
                        clear = False
                else:
                    n_yield += 1
            if clear and n_yield:
                yield_rows = np.empty(n_yield, dtype=np.int64)
                m = 0
                for r in range(n_obs, k):
                    if not is_sample[r]:
                        yield_rows[m] = r
                        m += 1
                clear = not against(a_cen[v:v + 1], a_rad[v:v + 1], a_cor[v:v + 1], a_lo[v:v + 1],
                                    a_hi[v:v + 1], c_cen, c_rad, c_cor, c_lo, c_hi, c_glo, c_ghi, yield_rows,
                                    chunk, gap, clearance, tolerance).any()
            if clear and soft_on:
                rows = _soft_rows(done, protected, v)
                if rows.shape[0]:
                    clear = not against(a_cen[v:v + 1], a_rad[v:v + 1], a_cor[v:v + 1], a_lo[v:v + 1],
                                        a_hi[v:v + 1], s_cen, s_rad, s_cor, s_lo, s_hi, s_glo, s_ghi, rows,
                                        chunk, gap, clearance, tolerance)[0].any()
            if clear:
                clear = _keeps_leader(v, cand_xy[v:v + 1], lead_of, done, xy_out, lc, lc_valid, frames, kk_re,
                                      d_hard, dt, heads0, trails, lengths, widths, d, pad, chunk, gap,
                                      clearance, tolerance)[0]
            if clear:
                chosen = CHOSEN_SAMPLE
        # the car-following profile, instead of a sample that is not clear
        if chosen == CHOSEN_NONE:
            rows = _soft_rows(done, protected, v) if soft_on else no_rows
            ok, xy, cen, rad, cor, lo, hi = follow_behind(
                p_flat[pa:pb], s0s[v], c_flat[ca:cb], c_cum[ca:cb], env_s[ea:eb], env_v[ea:eb], v0[v],
                v_lim[v], holds[v], cand_xy[v, 0, 0], cand_xy[v, 0, 1], lengths[v], dt, accel, decel,
                decel_max, widths[v] / 2 + gap, aligned_cos, buffer, heads0[v], trails[v], widths[v], d,
                pad, chunk, c_cen, c_rad, c_cor, c_lo, c_hi, c_glo, c_ghi, k, s_cen, s_rad, s_cor, s_lo,
                s_hi, s_glo, s_ghi, rows, gap, clearance, tolerance, rounds)
            if ok and _keeps_leader(v, xy.reshape((1, t, 2)), lead_of, done, xy_out, lc, lc_valid, frames,
                                    kk_re, d_hard, dt, heads0, trails, lengths, widths, d, pad, chunk, gap,
                                    clearance, tolerance)[0]:
                chosen = CHOSEN_FOLLOW
                xy_out[v] = xy
                _put(store, k, cen, rad, cor, lo, hi, 0)
            else:
                return pos          # the ladder, a promotion or a profile that does not keep the leader
        if chosen == CHOSEN_SAMPLE:
            xy_out[v] = cand_xy[v]
            _put(store, k, a_cen, a_rad, a_cor, a_lo, a_hi, v)
        source[v] = src_sample if chosen == CHOSEN_SAMPLE else src_follow
        owner[k] = v
        done[v] = True
        lc_valid[v] = False        # its continuation as a leader is that of this commitment
        is_sample[k] = chosen == CHOSEN_SAMPLE
        pos += 1
    return pos


@njit(cache=True)
def continuation(xy, kk, path, cum, decel_hard, dt, h0, trail, length, width, d, pad, chunk):
    """``fallback.resolve``'s ``continuation`` of one vehicle, fused: rows ``xy`` (m, T, 2)
    followed up to step ``kk``, then braking along ``path`` (arc lengths ``cum``) from the speed
    of step ``kk`` with ``fallback.hardest_stop_arcs`` (``decel_hard``: the ladder's hardest
    deceleration); their tractrix headings (start heading ``h0``, trailing point ``trail``),
    ``body_disks`` and ``chunk_boxes`` grown by radius + ``pad``. The same formulas as the numpy
    functions it replaces, in the same order; returns centres, radii, corners, lo, hi."""
    m, t = xy.shape[0], xy.shape[1]
    out = xy.copy()
    n_pts = t - kk
    t_total = (n_pts - 1) * dt
    sq = _squared_norms(path)
    s_rel = np.empty(n_pts)
    for r in range(m):
        v0 = max(math.hypot(xy[r, kk, 0] - xy[r, kk - 1, 0], xy[r, kk, 1] - xy[r, kk - 1, 1]) / dt, 0.0)
        decel = max(decel_hard, v0 / (t_total - dt)) if t_total > dt else decel_hard
        s_re = _project_one(path, cum, sq, xy[r, kk, 0], xy[r, kk, 1])[0]
        s_rel[0] = s_re
        acc = 0.0
        v_prev = v0
        for j in range(1, n_pts):
            v_j = max(v0 - decel * (j * dt), 0.0)
            acc += (v_prev + v_j) * 0.5 * dt
            s_rel[j] = s_re + acc
            v_prev = v_j
        pts = points_along_flat(path, s_rel)
        dx, dy = xy[r, kk, 0] - pts[0, 0], xy[r, kk, 1] - pts[0, 1]
        for j in range(n_pts):
            out[r, kk + j, 0] = pts[j, 0] + dx
            out[r, kk + j, 1] = pts[j, 1] + dy
    heads = tractrix(out, np.full(m, h0), np.full(m, trail))
    centers, radius, corners = body_disks(out, heads, np.full(m, length), np.full(m, width), d)
    lo, hi = chunk_boxes(centers, radius + pad, chunk)
    return centers, radius, corners, lo, hi


@njit(cache=True)
def path_frames(paths, starts):
    """``fallback.resolve``'s frame of each of n paths (n, P, 2) in one call: the arc lengths
    (``arc_lengths``, (n, max(P, 1))) and the arc length of each start (n, 2) on its own path: 0
    where the path begins exactly there, else ``project``'s of it (the same calls, row by row,
    as the walk made them one vehicle at a time)."""
    n = paths.shape[0]
    cum = np.empty((n, max(paths.shape[1], 1)))
    s0 = np.zeros(n)
    pt = np.empty((1, 2))
    for r in range(n):
        cum[r] = arc_lengths(paths[r])
        if paths[r, 0, 0] == starts[r, 0] and paths[r, 0, 1] == starts[r, 1]:
            continue
        pt[0, 0], pt[0, 1] = starts[r, 0], starts[r, 1]
        s0[r] = project(paths[r], cum[r], pt)[0][0]
    return cum, s0


@njit(cache=True)
def end_arcs(paths, cums, rows, pts):
    """(len(rows),) ``project``'s arc length of ``pts[r]`` (n, 2) on ``paths[r]`` (arc lengths
    ``cums[r]``) for each r of ``rows``: where the walk's samples end along their paths."""
    out = np.empty(rows.shape[0])
    pt = np.empty((1, 2))
    for i in range(rows.shape[0]):
        r = rows[i]
        pt[0, 0], pt[0, 1] = pts[r, 0], pts[r, 1]
        out[i] = project(paths[r], cums[r], pt)[0][0]
    return out


@njit(cache=True)
def coarse_paths(flat, starts):
    """Every reference path (stacked in ``flat``, rows ``starts[v]`` to ``starts[v + 1]``) at 2 m
    for ``yielding.blocker_ceilings``' search (``fallback.resolve``'s ``coarse_frame``: every
    other vertex of a path of more than 4, else the path) and its arc lengths (``arc_lengths``),
    stacked alike: (points, arc lengths, starts)."""
    n = starts.shape[0] - 1
    c_starts = np.zeros(n + 1, dtype=np.int64)
    for v in range(n):
        p = starts[v + 1] - starts[v]
        c_starts[v + 1] = c_starts[v] + ((p + 1) // 2 if p > 4 else p)
    pts = np.empty((c_starts[n], 2))
    cum = np.empty(c_starts[n])
    for v in range(n):
        a, p = starts[v], starts[v + 1] - starts[v]
        step = 2 if p > 4 else 1
        c = c_starts[v]
        for i in range(c_starts[v + 1] - c):
            pts[c + i, 0] = flat[a + i * step, 0]
            pts[c + i, 1] = flat[a + i * step, 1]
            cum[c + i] = 0.0 if i == 0 else cum[c + i - 1] + math.hypot(pts[c + i, 0] - pts[c + i - 1, 0],
                                                                         pts[c + i, 1] - pts[c + i - 1, 1])
    return pts, cum, c_starts


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of the walk: ``walk``, ``coarse_paths``, the
    frames and continuations, and the kernels they call, on a two-vehicle walk."""
    follow_kernels.warm_up()
    path = np.array([[0.0, 0.0], [1.0, 0.0]])
    continuation(np.zeros((1, 4, 2)), 1, path, np.array([0.0, 1.0]), 8.0, 0.1, 0.0, 3.0, 5.0, 1.8, 2, 0.8, 2)
    path_frames(path[None], np.zeros((1, 2)))
    end_arcs(path[None], np.array([[0.0, 1.0]]), np.zeros(1, dtype=np.int64), np.zeros((1, 2)))
    t, d, n = 8, 2, 2
    xy = np.zeros((n, t, 2))
    xy[1, :, 0] = 20.0 + np.arange(t)
    path = np.stack([np.arange(30.0), np.zeros(30)], axis=1)
    flat = np.concatenate([path, path])
    starts = np.array([0, 30, 60], dtype=np.int64)
    cum = np.concatenate([np.arange(30.0), np.arange(30.0)])
    coarse = coarse_paths(flat, starts)
    heads = np.zeros((n, t))
    lengths, widths = np.full(n, 5.0), np.full(n, 1.8)
    cen, rad, cor = body_disks(xy, heads, lengths, widths, d)
    lo, hi = chunk_boxes(cen, rad + 0.8, 4)

    def rows(m):
        return conflict_kernels.zero_rows(m, t, d, 2)

    none = np.zeros(n, dtype=np.bool_)
    ints = np.zeros(n, dtype=np.int64)
    walk(np.arange(n, dtype=np.int64), 0, 0, xy, (cen, rad, cor, lo, hi), none,
         np.zeros((n, n), dtype=np.bool_), rows(n), ints - 1, none.copy(), xy.copy(), ints.copy(),
         none.copy(), none.copy(), (flat, cum, starts), (cum.copy(), np.full(60, 13.9), starts), coarse,
         np.zeros(n), np.full(n, 10.0), np.full(n, 13.9), np.full(n, np.inf), lengths, widths, np.zeros(n),
         np.full(n, 3.0), rows(0), True, np.arange(n, dtype=np.int64), np.array([-1, 0], dtype=np.int64),
         rows(n), none.copy(), (0.1, 2.6, 4.5, 6.0, 0.7, 0.5, 1.6, 1.5, 0.02, 8.0, 0.8), (d, 4, 5, 4, 0, 2))
