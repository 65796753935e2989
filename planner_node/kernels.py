"""Compiled inner loops of the fallback walk (numba, no ROS).

The walk (``planner_node.fallback.resolve``) checks one vehicle's few candidate trajectories at a
time against the rows committed before it, a few hundred small checks per query. Written with
numpy, each check is dozens of array operations on tiny arrays, and their per-call overhead, not
arithmetic, was most of the query's time (8-lane MaxD: about 7 ms per walked vehicle). These
kernels do the same arithmetic in loops compiled by numba, with early exits: a pair stops at its
first conflicting step, a step stops at the first stage (disk bound, separating axes, exact
rectangle gap) that clears it.

Each kernel does what the numpy code it replaced did (named in its docstring), with the same
formulas in the same order, so the plans are the same (on 12 recorded walks: the same choices,
positions within 2e-14 m: libm's ``atan2``, used here, and numpy's vectorised ``arctan2`` differ
in the last bit for a few per cent of arguments); ``tests/planner_node/test_kernels.py`` checks
them against brute force over all pairs and steps with the numpy ``conflicts.rect_gap`` and
against plain references.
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
# beyond float rounding (SHRINK_ROUNDING_M). Until session 27 the floor was the clearance itself
# (the 1.5 m of the gap metric) and the rounding 1 mm: a follower creeping behind a standing
# leader lost up to 1 mm per query below 1.5 m (each query measures from the gap the last plan
# left) and after minutes of waiting stood 5 cm inside it (8-lane MedD, 250 m of phase demand);
# with the floor at the clearance exactly, sub-millimetre differences between the planned and the
# executed bodies still read 1.4997 m.
JAM_FLOOR_MARGIN_M = 0.01
SHRINK_ROUNDING_M = 1e-6


def f64(a) -> np.ndarray:
    """``a`` as a writable C-contiguous float64 array, the one array type the kernels are compiled
    for (a read-only or strided array would compile another specialisation mid-query); no copy
    when it is one already."""
    out = np.ascontiguousarray(a, dtype=np.float64)
    return out if out.flags.writeable else out.copy()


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
def arc_lengths(path):
    """``yielding.arc_lengths``: 0 then the running sum of the segment lengths (libm's ``hypot``,
    as numpy's; ``cumsum`` adds in order), (max(N, 1),) for an (N, 2) path."""
    n = path.shape[0]
    out = np.empty(max(n, 1))
    out[0] = 0.0
    for i in range(1, n):
        out[i] = out[i - 1] + math.hypot(path[i, 0] - path[i - 1, 0], path[i, 1] - path[i - 1, 1])
    return out


@njit(cache=True)
def arc_lengths_rows(paths):
    """``arc_lengths`` of each row of (K, N, 2) paths: (K, max(N, 1))."""
    out = np.empty((paths.shape[0], max(paths.shape[1], 1)))
    for r in range(paths.shape[0]):
        out[r] = arc_lengths(paths[r])
    return out


@njit(cache=True)
def at_arc_length(path, cum, s):
    """``confirmation.at_arc_length`` for a flat (M,) array ``s``: (M, 2) points at those arc
    lengths of a polyline of at least 2 points (cumulative lengths ``cum``), extrapolated straight
    past either end; the same arithmetic in the same order."""
    last = path.shape[0] - 2
    out = np.empty((s.shape[0], 2))
    for m in range(s.shape[0]):
        idx = min(max(np.searchsorted(cum, s[m], side="right") - 1, 0), last)
        u = (s[m] - cum[idx]) / max(cum[idx + 1] - cum[idx], 1e-12)
        for c in range(2):
            out[m, c] = path[idx, c] + u * (path[idx + 1, c] - path[idx, c])
    return out


@njit(cache=True)
def points_along(path, s):
    """``fallback.points_along`` for a flat (M,) array of arc lengths: (M, 2) positions, held at
    the start, extrapolated straight only past the end; zero-length segments are skipped."""
    p_n = path.shape[0]
    keep = np.empty(p_n, dtype=np.int64)
    kept = 1
    keep[0] = 0
    for v in range(1, p_n):
        if math.hypot(path[v, 0] - path[v - 1, 0], path[v, 1] - path[v - 1, 1]) > 1e-6:
            keep[kept] = v
            kept += 1
    out = np.empty((s.shape[0], 2))
    if kept < 2:
        for m in range(s.shape[0]):
            out[m, 0] = path[0, 0]
            out[m, 1] = path[0, 1]
        return out
    cum = np.empty(kept)
    cum[0] = 0.0
    for v in range(1, kept):
        a, b = keep[v - 1], keep[v]
        cum[v] = cum[v - 1] + math.hypot(path[b, 0] - path[a, 0], path[b, 1] - path[a, 1])
    last = kept - 2
    for m in range(s.shape[0]):
        idx = np.searchsorted(cum, s[m], side="right") - 1
        idx = min(max(idx, 0), last)
        u = (s[m] - cum[idx]) / (cum[idx + 1] - cum[idx])
        if idx != last:
            u = min(max(u, 0.0), 1.0)
        u = max(u, 0.0)
        a, b = keep[idx], keep[idx + 1]
        out[m, 0] = path[a, 0] + u * (path[b, 0] - path[a, 0])
        out[m, 1] = path[a, 1] + u * (path[b, 1] - path[a, 1])
    return out


@njit(cache=True)
def points_along_each(flat, starts, s):
    """``points_along`` of row r of ``s`` (n, T) along path r, the paths stacked in ``flat``
    (rows ``starts[r]`` to ``starts[r + 1]``): (n, T, 2)."""
    n, t = s.shape
    out = np.empty((n, t, 2))
    for r in range(n):
        out[r] = points_along(flat[starts[r]:starts[r + 1]], s[r])
    return out


@njit(cache=True)
def _on_segment(x, y, ax, ay, bx, by):
    """Nearest point of segment a-b to (x, y): its parameter u in [0, 1], the squared distance,
    and the squared length (at least 1e-12)."""
    dx, dy = bx - ax, by - ay
    l2 = max(dx * dx + dy * dy, 1e-12)
    u = min(max(((x - ax) * dx + (y - ay) * dy) / l2, 0.0), 1.0)
    ex, ey = x - ax - u * dx, y - ay - u * dy
    return u, ex * ex + ey * ey, l2


@njit(cache=True)
def _squared_norms(path):
    sq = np.empty(path.shape[0])
    for v in range(path.shape[0]):
        sq[v] = path[v, 0] * path[v, 0] + path[v, 1] * path[v, 1]
    return sq


@njit(cache=True)
def _project_one(path, cum, sq, x, y):
    """``project`` of one point (``sq``: the vertices' squared norms): arc length, lateral
    distance and unit tangent (tx, ty)."""
    kv = 0
    best_v = np.inf
    for v in range(path.shape[0]):
        d2v = sq[v] - 2.0 * (x * path[v, 0] + y * path[v, 1])
        if d2v < best_v:
            best_v = d2v
            kv = v
    return _project_at(path, cum, x, y, kv)


@njit(cache=True)
def _project_at(path, cum, x, y, kv):
    """The segment part of ``_project_one``, from the nearest vertex ``kv``."""
    p_n = path.shape[0]
    best_s, best_d2, tx, ty = 0.0, np.inf, 0.0, 0.0
    for seg in (min(max(kv - 1, 0), p_n - 2), min(max(kv, 0), p_n - 2)):
        u, d2, l2 = _on_segment(x, y, path[seg, 0], path[seg, 1], path[seg + 1, 0], path[seg + 1, 1])
        if d2 < best_d2:
            dx, dy = path[seg + 1, 0] - path[seg, 0], path[seg + 1, 1] - path[seg, 1]
            best_d2 = d2
            ln = math.sqrt(l2)
            best_s = cum[seg] + u * ln
            tx, ty = dx / ln, dy / ln
    return best_s, math.sqrt(best_d2), tx, ty


GROUP_VERTICES = 8       # vertices per box of ``_vertex_groups``


@njit(cache=True)
def _vertex_groups(path):
    """(groups, 4) box (lo x, lo y, hi x, hi y) of each run of ``GROUP_VERTICES`` path vertices,
    and the longest segment of the path."""
    p_n = path.shape[0]
    g_n = -(-p_n // GROUP_VERTICES)
    box = np.empty((g_n, 4))
    for g in range(g_n):
        lx, ly, hx, hy = np.inf, np.inf, -np.inf, -np.inf
        for v in range(g * GROUP_VERTICES, min((g + 1) * GROUP_VERTICES, p_n)):
            lx, hx = min(lx, path[v, 0]), max(hx, path[v, 0])
            ly, hy = min(ly, path[v, 1]), max(hy, path[v, 1])
        box[g, 0], box[g, 1], box[g, 2], box[g, 3] = lx, ly, hx, hy
    longest = 0.0
    for v in range(1, p_n):
        longest = max(longest, math.hypot(path[v, 0] - path[v - 1, 0], path[v, 1] - path[v - 1, 1]))
    return box, longest


@njit(cache=True)
def _nearest_vertex_within(path, sq, box, x, y, r):
    """``_project_one``'s nearest vertex, looked for only in the groups of ``_vertex_groups`` whose
    box is within ``r`` of (x, y); -1 when none is. When the true nearest vertex is within ``r``,
    the answer is ``_project_one``'s to the bit (every vertex nearer than it is within ``r``
    too, and the groups are scanned in vertex order, so ties break the same way)."""
    kv = -1
    best_v = np.inf
    p_n = path.shape[0]
    for g in range(box.shape[0]):
        ox = max(box[g, 0] - x, x - box[g, 2], 0.0)
        oy = max(box[g, 1] - y, y - box[g, 3], 0.0)
        if ox * ox + oy * oy > r * r:
            continue
        for v in range(g * GROUP_VERTICES, min((g + 1) * GROUP_VERTICES, p_n)):
            d2v = sq[v] - 2.0 * (x * path[v, 0] + y * path[v, 1])
            if d2v < best_v:
                best_v = d2v
                kv = v
    return kv


@njit(cache=True)
def project(path, cum, pts):
    """``yielding.project`` for a flat (M, 2) array of points: arc length (M,), lateral distance
    (M,) and unit tangent (M, 2) of the nearest path point (nearest vertex, then the better of its
    two segments)."""
    m_n = pts.shape[0]
    s_out = np.empty(m_n)
    d_out = np.empty(m_n)
    tan = np.empty((m_n, 2))
    sq = _squared_norms(path)
    for m in range(m_n):
        s_out[m], d_out[m], tan[m, 0], tan[m, 1] = _project_one(path, cum, sq, pts[m, 0], pts[m, 1])
    return s_out, d_out, tan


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
def project_polyline(path, x, y):
    """``confirmation.project``: (arc length of the closest point, distance to it) of the point
    (x, y) over every segment of ``path`` (P >= 2; the first of equally near segments)."""
    best_d, best_k, best_u, best_l2 = np.inf, 0, 0.0, 1.0
    for k in range(path.shape[0] - 1):
        ax, ay = path[k, 0], path[k, 1]
        dx, dy = path[k + 1, 0] - ax, path[k + 1, 1] - ay
        l2 = max(dx * dx + dy * dy, 1e-12)
        u = min(max(((x - ax) * dx + (y - ay) * dy) / l2, 0.0), 1.0)
        dist = math.hypot(x - (ax + u * dx), y - (ay + u * dy))
        if dist < best_d:
            best_d, best_k, best_u, best_l2 = dist, k, u, l2
    s = 0.0
    for k in range(best_k):
        s += math.hypot(path[k + 1, 0] - path[k, 0], path[k + 1, 1] - path[k, 1])
    return s + best_u * math.sqrt(best_l2), best_d


@njit(cache=True)
def chain_task_points(path, cum, x, y, offsets, reach):
    """``confirmation.confirm``'s points of one vehicle on its route chain (``path``, arc lengths
    ``cum``), in one call: the arc length s0 of its position (x, y) (``project_polyline``), the
    reference points at s0 + ``offsets`` with the first replaced by the position, and the goal
    ``reach`` ahead, capped at the chain's end (``at_arc_length``). The same calls in the same
    order as the Python code they replace; returns (s0, points (M, 2), goal (2,))."""
    s0 = project_polyline(path, x, y)[0]
    ahead = at_arc_length(path, cum, s0 + offsets)
    ahead[0, 0] = x
    ahead[0, 1] = y
    remaining = cum[cum.shape[0] - 1] - s0
    at = np.empty(1)
    at[0] = s0 + min(reach, max(remaining, 0.0))
    goal = at_arc_length(path, cum, at)[0].copy()
    return s0, ahead, goal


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
        pts = points_along(path, s_rel)
        dx, dy = xy[r, kk, 0] - pts[0, 0], xy[r, kk, 1] - pts[0, 1]
        for j in range(n_pts):
            out[r, kk + j, 0] = pts[j, 0] + dx
            out[r, kk + j, 1] = pts[j, 1] + dy
    heads = tractrix(out, np.full(m, h0), np.full(m, trail))
    centers, radius, corners = body_disks(out, heads, np.full(m, length), np.full(m, width), d)
    lo, hi = chunk_boxes(centers, radius + pad, chunk)
    return centers, radius, corners, lo, hi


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
        pts = points_along(path, s0 + s_rel)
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
    """Compile (or load from the cache) every kernel, so the first planning query does not pay it."""
    t, d = 3, 2
    cen = np.zeros((1, t, d, 2))
    cor = np.zeros((1, t, 4, 2))
    box = np.zeros((1, 1, 2))
    whole = np.zeros((1, 2))
    rad = np.ones(1)
    against(cen, rad, cor, box, box, cen, rad, cor, box, box, whole, whole, np.zeros(1, dtype=np.int64),
            3, 1.6, 1.5, 0.02)
    detect_pairs(cen, rad, cor, box, box, np.ones((1, 1), dtype=np.bool_), False, 3, 1.6, 1.5, 0.02)
    tractrix(np.zeros((1, t, 2)), np.zeros(1), np.ones(1))
    follow_profile(0.0, 1.0, np.zeros(t), False, np.full(t, np.inf), 0.1, 2.6, 4.5, 6.0,
                   np.zeros(2), np.ones(2), False)
    xy = np.zeros((1, t, 2))
    centers, _, _ = body_disks(xy, np.zeros((1, t)), np.ones(1), np.ones(1), d)
    chunk_boxes(centers, np.ones(1), 2)
    path = np.array([[0.0, 0.0], [1.0, 0.0]])
    points_along(path, np.zeros(t))
    at_arc_length(path, np.array([0.0, 1.0]), np.zeros(t))
    arc_lengths(path)
    project(path, np.array([0.0, 1.0]), np.zeros((t, 2)))
    path_frames(path[None], np.zeros((1, 2)))
    end_arcs(path[None], np.array([[0.0, 1.0]]), np.zeros(1, dtype=np.int64), np.zeros((1, 2)))
    nearest_vertex_distance(xy, path[None])
    project_polyline(path, 0.5, 0.5)
    brake_ahead(np.ones(2), np.array([0.0, 1.0]), 2.0)
    arc_lengths_rows(path[None])
    points_along_each(path, np.array([0, 2]), np.zeros((1, t)))
    brake_ahead_rows(np.ones((1, 2)), np.array([[0.0, 1.0]]), 2.0)
    unwrap_rows(np.zeros((1, 3)))
    continuation(np.zeros((1, 4, 2)), 1, path, np.array([0.0, 1.0]), 8.0, 0.1, 0.0, 3.0, 5.0, 1.8, d, 0.8, 2)
    per_step = np.zeros((1, t))
    blocker_ceilings(path, np.array([0.0, 1.0]), 0.0, cor, per_step, per_step, 1.0, 0.7, 1.6, 0.5, 4.5)
    rows = np.zeros(1, dtype=np.int64)
    add_blockers(path, np.array([0.0, 1.0]), 0.0, cor, rows, cor, rows[:0], 0.1, 1.0, 0.7, 1.6, 0.5, 4.5,
                 np.full(t, np.inf))
    cum = np.array([0.0, 1.0])
    follow_behind(path, 0.0, path, cum, cum, np.ones(2), 1.0, 2.0, np.inf, 0.0, 0.0, 4.5, 0.1, 2.6, 4.5, 6.0,
                  1.7, 0.7, 0.5, 0.0, 3.0, 1.8, d, 0.8, 3,
                  cen, rad, cor, box, box, whole, whole, 1, cen, rad, cor, box, box, whole, whole, rows,
                  1.6, 1.5, 0.02, 5)
