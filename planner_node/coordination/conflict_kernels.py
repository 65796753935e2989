"""Compiled inner loops of the conflict checks (numba, no ROS): bodies, boxes, tractrix headings,
the pair-by-pair check and the all-pairs detection of ``planner_node.coordination.conflicts``.

The walk (``planner_node.safety.fallback.resolve``) checks one vehicle's few candidate
trajectories at a time against the rows committed before it, a few hundred small checks per
query. Written with numpy, each check is dozens of array operations on tiny arrays, and their
per-call overhead, not arithmetic, was most of the query's time (8-lane MaxD: about 7 ms per
walked vehicle). These kernels do the same arithmetic in loops compiled by numba, with early
exits: a pair stops at its first conflicting step, a step stops at the first stage (disk bound,
separating axes, exact rectangle gap) that clears it.

Each kernel does what the numpy code it replaced did (named in its docstring), with the same
formulas in the same order, so the plans are the same (on 12 recorded walks: the same choices,
positions within 2e-14 m: libm's ``atan2``, used here, and numpy's vectorised ``arctan2`` differ
in the last bit for a few per cent of arguments); the tests check them against brute force over
all pairs and steps with the numpy ``conflicts.rect_gap`` and against plain references.
Compiled code is cached on disk next to this module (``cache=True``); the first call in a fresh
checkout compiles (a few seconds), and ``warm_up()`` lets a node pay that before its first timed
query.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# A pair closer than gap_m at a plan's start (a jam) may close in by tolerance_m per plan, but
# never below clearance_m + JAM_FLOOR_MARGIN_M; one already below that floor may not close in
# beyond float rounding (SHRINK_ROUNDING_M). With the floor at the clearance
# itself (the 1.5 m of the gap metric) and 1 mm of rounding, a follower creeping behind a standing
# leader lost up to 1 mm per query below 1.5 m (each query measures from the gap the last plan
# left) and after minutes of waiting would stand 5 cm inside it (8-lane MedD, 250 m of phase demand);
# with the floor at the clearance exactly, sub-millimetre differences between the planned and the
# executed bodies still read 1.4997 m.
JAM_FLOOR_MARGIN_M = 0.01
SHRINK_ROUNDING_M = 1e-6


@njit(cache=True)
def _sat_gap(ca, cb):
    """``conflicts.sat_gap`` of two rectangles (4, 2) each."""
    best = -np.inf
    for ax in range(4):
        if ax == 0:
            ex, ey = ca[1, 0] - ca[0, 0], ca[1, 1] - ca[0, 1]
        elif ax == 1:
            ex, ey = ca[3, 0] - ca[0, 0], ca[3, 1] - ca[0, 1]
        elif ax == 2:
            ex, ey = cb[1, 0] - cb[0, 0], cb[1, 1] - cb[0, 1]
        else:
            ex, ey = cb[3, 0] - cb[0, 0], cb[3, 1] - cb[0, 1]
        nrm = max(math.sqrt(ex * ex + ey * ey), 1e-12)
        ex = ex / nrm
        ey = ey / nrm
        a_min = np.inf
        a_max = -np.inf
        b_min = np.inf
        b_max = -np.inf
        for c in range(4):
            pa = ca[c, 0] * ex + ca[c, 1] * ey
            pb = cb[c, 0] * ex + cb[c, 1] * ey
            a_min = min(a_min, pa)
            a_max = max(a_max, pa)
            b_min = min(b_min, pb)
            b_max = max(b_max, pb)
        best = max(best, max(b_min - a_max, a_min - b_max))
    return best


@njit(cache=True)
def _point_segment(px, py, ax, ay, bx, by):
    abx, aby = bx - ax, by - ay
    apx, apy = px - ax, py - ay
    u = (apx * abx + apy * aby) / max(abx * abx + aby * aby, 1e-12)
    u = min(max(u, 0.0), 1.0)
    dx = apx - u * abx
    dy = apy - u * aby
    return math.sqrt(dx * dx + dy * dy)


@njit(cache=True)
def _rect_gap(ca, cb, sat):
    """``conflicts.rect_gap``: exact gap of two rectangles, 0 when they overlap (``sat`` <= 0)."""
    if not sat > 0:
        return 0.0
    dist = np.inf
    for e in range(4):
        f = (e + 1) % 4
        for c in range(4):
            dist = min(dist, _point_segment(ca[c, 0], ca[c, 1], cb[e, 0], cb[e, 1], cb[f, 0], cb[f, 1]))
            dist = min(dist, _point_segment(cb[c, 0], cb[c, 1], ca[e, 0], ca[e, 1], ca[f, 0], ca[f, 1]))
    return dist


@njit(cache=True)
def _pair_gap(a_cen, a_cor, i, b_cen, b_cor, j, s, radii, gap_m):
    """Gap of one pair at one step: the exact rectangle gap where the disk bound (closest disk
    centres minus both radii) and then the separating-axes bound are below ``gap_m`` (the
    threshold the caller decides with), else the larger of those bounds: a lower bound of the
    exact gap, at least ``gap_m``."""
    d = a_cen.shape[2]
    e = b_cen.shape[2]
    near = np.inf
    for p in range(d):
        for q in range(e):
            dx = a_cen[i, s, p, 0] - b_cen[j, s, q, 0]
            dy = a_cen[i, s, p, 1] - b_cen[j, s, q, 1]
            near = min(near, math.sqrt(dx * dx + dy * dy))
    lower = near - radii
    if not lower < gap_m:
        return lower
    sat = _sat_gap(a_cor[i, s], b_cor[j, s])
    if not sat < gap_m:
        return max(lower, sat)
    return _rect_gap(a_cor[i, s], b_cor[j, s], sat)


@njit(cache=True)
def _same_corners(cor, i, s, r):
    """Row i's rectangle corners at step s are bit-identical to those at step r."""
    same = True
    for c in range(4):
        same = same and cor[i, s, c, 0] == cor[i, r, c, 0] and cor[i, s, c, 1] == cor[i, r, c, 1]
    return same


@njit(cache=True)
def _same_body(cen, cor, i, s, r):
    """Row i's disk centres and corners at step s are bit-identical to those at step r."""
    for p in range(cen.shape[2]):
        if cen[i, s, p, 0] != cen[i, r, p, 0] or cen[i, s, p, 1] != cen[i, r, p, 1]:
            return False
    return _same_corners(cor, i, s, r)


@njit(cache=True)
def _first_conflict(a_cen, a_rad, a_cor, a_lo, a_hi, i, b_cen, b_rad, b_cor, b_lo, b_hi, j,
                    chunk, gap_m, clearance_m, tolerance_m):
    """First step >= 1 at which rows i of a and j of b conflict (``FootprintModel.is_conflict``:
    closer than ``gap_m`` and closer than at step 0), and the gap there; (-1, 0.0) when none.
    Only chunks whose boxes overlap are looked at; the last chunk repeats the last step."""
    t = a_cen.shape[1]
    radii = a_rad[i] + b_rad[j]
    # Conflict at step s: g < gap_m and (g < d0 - tolerance_m or
    # (g < clearance_m + JAM_FLOOR_MARGIN_M and g < d0 - SHRINK_ROUNDING_M)),
    # i.e. g < thr with thr below. Until d0 is needed thr is gap_m; from then on _pair_gap stops at
    # its bounds once one reaches thr (both are lower bounds of the exact gap: the disks cover the
    # rectangle, and a separating axis's projected gap is at most the distance), so the exact gap
    # is computed only where it can decide a conflict, and a gap below thr is always the exact one.
    # A step where both bodies are where they were at the step checked just before it (standing
    # vehicles: bit-identical centres and corners) has that step's gap, which was no conflict.
    thr = gap_m
    have_d0 = False
    last = -2
    for cc in range(a_lo.shape[1]):
        if not (a_lo[i, cc, 0] <= b_hi[j, cc, 0] and b_lo[j, cc, 0] <= a_hi[i, cc, 0]
                and a_lo[i, cc, 1] <= b_hi[j, cc, 1] and b_lo[j, cc, 1] <= a_hi[i, cc, 1]):
            continue
        for k in range(chunk):
            s = min(cc * chunk + k, t - 1)
            if s < 1:
                continue
            repeat = s == last or (s == last + 1 and _same_body(a_cen, a_cor, i, s, last)
                                   and _same_body(b_cen, b_cor, j, s, last))
            last = s
            if repeat:
                continue
            g = _pair_gap(a_cen, a_cor, i, b_cen, b_cor, j, s, radii, thr)
            if not g < thr:
                continue
            if not have_d0:
                have_d0 = True
                d0 = _pair_gap(a_cen, a_cor, i, b_cen, b_cor, j, 0, radii, gap_m)
                if np.isnan(d0):
                    return -1, 0.0      # nothing is closer than NaN
                floor = clearance_m + JAM_FLOOR_MARGIN_M
                thr = min(gap_m, max(d0 - tolerance_m, min(floor, d0 - SHRINK_ROUNDING_M)))
                if not thr > 0.0:
                    return -1, 0.0      # exact gaps are >= 0
                if not g < thr:
                    continue
            return s, g
    return -1, 0.0


@njit(cache=True)
def _whole_boxes(lo, hi):
    """(n, 2) lo and hi of each row's boxes over all chunks."""
    n = lo.shape[0]
    glo = np.empty((n, 2))
    ghi = np.empty((n, 2))
    for i in range(n):
        for ax in range(2):
            glo[i, ax] = np.inf
            ghi[i, ax] = -np.inf
            for cc in range(lo.shape[1]):
                glo[i, ax] = min(glo[i, ax], lo[i, cc, ax])
                ghi[i, ax] = max(ghi[i, ax], hi[i, cc, ax])
    return glo, ghi


@njit(cache=True)
def against(a_cen, a_rad, a_cor, a_lo, a_hi, b_cen, b_rad, b_cor, b_lo, b_hi, b_glo, b_ghi, b_rows,
            chunk, gap_m, clearance_m, tolerance_m):
    """``conflicts.conflicts_against_boxes``: (m, len(b_rows)) bool, row a of the candidates
    conflicts with row ``b_rows[jj]`` of the others at some step >= 1."""
    m, c = a_cen.shape[0], b_rows.shape[0]
    out = np.zeros((m, c), dtype=np.bool_)
    a_glo, a_ghi = _whole_boxes(a_lo, a_hi)
    for i in range(m):
        for jj in range(c):
            j = b_rows[jj]
            if not (a_glo[i, 0] <= b_ghi[j, 0] and b_glo[j, 0] <= a_ghi[i, 0]
                    and a_glo[i, 1] <= b_ghi[j, 1] and b_glo[j, 1] <= a_ghi[i, 1]):
                continue
            step, _ = _first_conflict(a_cen, a_rad, a_cor, a_lo, a_hi, i, b_cen, b_rad, b_cor, b_lo, b_hi, j,
                                      chunk, gap_m, clearance_m, tolerance_m)
            out[i, jj] = step >= 0
    return out


@njit(cache=True)
def tractrix(xy, h0, trail):
    """``conflicts.trajectory_headings`` with a length: (n, T) headings, the body pointing from
    the trailing point (``trail`` behind the front) to the front at every step."""
    n, t = xy.shape[0], xy.shape[1]
    out = np.empty((n, t))
    for i in range(n):
        h = h0[i]
        out[i, 0] = h
        rx = xy[i, 0, 0] - trail[i] * math.cos(h)
        ry = xy[i, 0, 1] - trail[i] * math.sin(h)
        for k in range(1, t):
            dx = xy[i, k, 0] - rx
            dy = xy[i, k, 1] - ry
            if dx * dx + dy * dy > 1e-18:
                h = math.atan2(dy, dx)
            rx = xy[i, k, 0] - trail[i] * math.cos(h)
            ry = xy[i, k, 1] - trail[i] * math.sin(h)
            out[i, k] = h
    return out


@njit(cache=True)
def body_disks(xy, heading, length, width, d):
    """``conflicts.body_disks``: disk centres (n, T, D, 2), radii (n,) and rectangle corners
    (n, T, 4, 2) of bodies whose front bumper is at ``xy`` (n, T, 2)."""
    n, t = xy.shape[0], xy.shape[1]
    centers = np.empty((n, t, d, 2))
    corners = np.empty((n, t, 4, 2))
    radius = np.empty(n)
    for i in range(n):
        ln = length[i]
        hw = width[i] / 2
        radius[i] = math.hypot(ln / (2 * d), hw)
        for k in range(t):
            ux = math.cos(heading[i, k])
            uy = math.sin(heading[i, k])
            x = xy[i, k, 0]
            y = xy[i, k, 1]
            for p in range(d):
                off = (p + 0.5) * (ln / d)
                centers[i, k, p, 0] = x - ux * off
                centers[i, k, p, 1] = y - uy * off
            nx = -uy * hw
            ny = ux * hw
            rx = x - ux * ln
            ry = y - uy * ln
            corners[i, k, 0, 0] = x + nx
            corners[i, k, 0, 1] = y + ny
            corners[i, k, 1, 0] = x - nx
            corners[i, k, 1, 1] = y - ny
            corners[i, k, 2, 0] = rx - nx
            corners[i, k, 2, 1] = ry - ny
            corners[i, k, 3, 0] = rx + nx
            corners[i, k, 3, 1] = ry + ny
    return centers, radius, corners


@njit(cache=True)
def chunk_boxes(centers, pad, chunk):
    """``conflicts._chunk_boxes``: per chunk of ``chunk`` steps, the axis-aligned box (lo, hi:
    (n, n_chunks, 2)) of all disk centres, grown by ``pad`` (n,); the last chunk repeats the last step."""
    n, t, d = centers.shape[0], centers.shape[1], centers.shape[2]
    n_chunks = -(-t // chunk)
    lo = np.empty((n, n_chunks, 2))
    hi = np.empty((n, n_chunks, 2))
    for i in range(n):
        for c in range(n_chunks):
            lx, ly, hx, hy = np.inf, np.inf, -np.inf, -np.inf
            for k in range(c * chunk, min((c + 1) * chunk, t)):
                for p in range(d):
                    x = centers[i, k, p, 0]
                    y = centers[i, k, p, 1]
                    lx = min(lx, x)
                    hx = max(hx, x)
                    ly = min(ly, y)
                    hy = max(hy, y)
            lo[i, c, 0] = lx - pad[i]
            lo[i, c, 1] = ly - pad[i]
            hi[i, c, 0] = hx + pad[i]
            hi[i, c, 1] = hy + pad[i]
    return lo, hi


@njit(cache=True)
def _closest_disks(a_cen, i, b_cen, j, s):
    """Index (p * D + q) of the closest disk centres of rows i and j at step s (the first of equals)."""
    d = a_cen.shape[2]
    e = b_cen.shape[2]
    near = np.inf
    arg = 0
    for p in range(d):
        for q in range(e):
            dx = a_cen[i, s, p, 0] - b_cen[j, s, q, 0]
            dy = a_cen[i, s, p, 1] - b_cen[j, s, q, 1]
            dist = math.sqrt(dx * dx + dy * dy)
            if dist < near:
                near = dist
                arg = p * e + q
    return arg


@njit(cache=True)
def detect_pairs(cen, rad, cor, lo, hi, mask, has_mask, chunk, gap_m, clearance_m, tolerance_m):
    """``conflicts.detect_conflicts`` over all pairs i < j (those ``mask`` allows): for each
    conflicting pair its first conflicting step, the gap there and the closest disk pair, as
    arrays (i, j, step, gap, disk index p * D + q), in pair order."""
    n = cen.shape[0]
    glo, ghi = _whole_boxes(lo, hi)
    cap = 64
    out_i = np.empty(cap, dtype=np.int64)
    out_j = np.empty(cap, dtype=np.int64)
    out_s = np.empty(cap, dtype=np.int64)
    out_g = np.empty(cap)
    out_a = np.empty(cap, dtype=np.int64)
    m = 0
    for i in range(n):
        for j in range(i + 1, n):
            if has_mask and not mask[i, j]:
                continue
            if not (glo[i, 0] <= ghi[j, 0] and glo[j, 0] <= ghi[i, 0]
                    and glo[i, 1] <= ghi[j, 1] and glo[j, 1] <= ghi[i, 1]):
                continue
            first, first_g = _first_conflict(cen, rad, cor, lo, hi, i, cen, rad, cor, lo, hi, j,
                                             chunk, gap_m, clearance_m, tolerance_m)
            if first < 0:
                continue
            if m == cap:
                cap *= 2
                out_i = np.concatenate((out_i, np.empty(cap - m, dtype=np.int64)))
                out_j = np.concatenate((out_j, np.empty(cap - m, dtype=np.int64)))
                out_s = np.concatenate((out_s, np.empty(cap - m, dtype=np.int64)))
                out_g = np.concatenate((out_g, np.empty(cap - m)))
                out_a = np.concatenate((out_a, np.empty(cap - m, dtype=np.int64)))
            out_i[m] = i
            out_j[m] = j
            out_s[m] = first
            out_g[m] = first_g
            out_a[m] = _closest_disks(cen, i, cen, j, first)
            m += 1
    return out_i[:m], out_j[:m], out_s[:m], out_g[:m], out_a[:m]


def zero_rows(n: int, t: int, d: int, chunks: int) -> tuple[np.ndarray, ...]:
    """n rows of bodies as the kernels take them, all zeros: disk centres (n, t, d, 2), radii (n,),
    corners (n, t, 4, 2), chunk boxes lo and hi (n, chunks, 2), whole-horizon boxes lo and hi
    (n, 2) (storage to fill, or no rows at all with n = 0)."""
    return (np.zeros((n, t, d, 2)), np.zeros(n), np.zeros((n, t, 4, 2)), np.zeros((n, chunks, 2)),
            np.zeros((n, chunks, 2)), np.zeros((n, 2)), np.zeros((n, 2)))


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of this module."""
    t, d = 3, 2
    cen, rad, cor, box, _, whole, _ = zero_rows(1, t, d, 1)
    against(cen, rad, cor, box, box, cen, rad, cor, box, box, whole, whole, np.zeros(1, dtype=np.int64),
            3, 1.6, 1.5, 0.02)
    detect_pairs(cen, rad, cor, box, box, np.ones((1, 1), dtype=np.bool_), False, 3, 1.6, 1.5, 0.02)
    tractrix(np.zeros((1, t, 2)), np.zeros(1), np.ones(1))
    centers, _, _ = body_disks(np.zeros((1, t, 2)), np.zeros((1, t)), np.ones(1), np.ones(1), d)
    chunk_boxes(centers, np.ones(1), 2)
