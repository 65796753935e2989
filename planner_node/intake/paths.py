"""The lane paths' geometry, compiled (numba, no ROS): arc lengths, points at arc lengths,
projections onto a path, and the points of a vehicle's path that ``confirmation.confirm`` takes.

Path confirmation makes about a thousand projections a query at 8-lane MaxD, the walk
(``planner_node.safety``) a few hundred more and places every fallback profile and sample on
its path (``points_along``); numpy's per-call overhead on these small arrays was most of their
time. Each kernel keeps the formulas and the order of the numpy code it replaced (named in its
docstring), so the values are the same (the tests compare them to the bit where they were).
``points_along`` and ``points_along_each`` are the Python faces (any shape of arc lengths; the
paths of one call may differ in length).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from planner_node.numba_cache import f64


def points_along(path_xy: np.ndarray, s_m: np.ndarray) -> np.ndarray:
    """Positions at arc lengths s (any shape) along a polyline; held at the end (never extrapolated back)."""
    s = np.asarray(s_m, dtype=float)
    pts = points_along_flat(f64(path_xy), f64(s.reshape(-1)))
    return pts.reshape((*s.shape, 2))


def points_along_each(paths_xy: list[np.ndarray], s_m: np.ndarray) -> np.ndarray:
    """(n, T, 2): ``points_along(paths_xy[r], s_m[r])`` for each row r of ``s_m`` (n, T), in
    one compiled call (the paths may differ in length)."""
    s = f64(s_m)
    if s.ndim != 2 or s.shape[0] != len(paths_xy):
        raise ValueError(f"need one row of arc lengths per path, got {s.shape} for {len(paths_xy)} paths")
    if not paths_xy:
        return np.zeros((0, s.shape[1], 2))
    if min(len(p) for p in paths_xy) < 1:
        raise ValueError("every path needs at least one point")
    flat = f64(np.concatenate([np.asarray(p, dtype=float).reshape(-1, 2) for p in paths_xy]))
    starts = np.concatenate([[0], np.cumsum([len(p) for p in paths_xy])]).astype(np.int64)
    return points_along_rows(flat, starts, s)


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
def points_along_flat(path, s):
    """``points_along`` for a flat (M,) array of arc lengths: (M, 2) positions, held at the start,
    extrapolated straight only past the end; zero-length segments are skipped."""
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
def points_along_rows(flat, starts, s):
    """``points_along_flat`` of row r of ``s`` (n, T) along path r, the paths stacked in ``flat``
    (rows ``starts[r]`` to ``starts[r + 1]``): (n, T, 2)."""
    n, t = s.shape
    out = np.empty((n, t, 2))
    for r in range(n):
        out[r] = points_along_flat(flat[starts[r]:starts[r + 1]], s[r])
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
def chain_task_points(path, cum, x, y, offsets):
    """``confirmation.confirm``'s points of one vehicle on its route chain (``path``, arc lengths
    ``cum``), in one call: the arc length s0 of its position (x, y) (``project_polyline``) and the
    reference points at s0 + ``offsets`` with the first replaced by the position. The same calls in
    the same order as the Python code they replace; returns (s0, points (M, 2))."""
    s0 = project_polyline(path, x, y)[0]
    ahead = at_arc_length(path, cum, s0 + offsets)
    ahead[0, 0] = x
    ahead[0, 1] = y
    return s0, ahead


def warm_up() -> None:
    """Compile (or load from the cache) every kernel of this module."""
    t = 3
    path = np.array([[0.0, 0.0], [1.0, 0.0]])
    cum = np.array([0.0, 1.0])
    points_along_flat(path, np.zeros(t))
    points_along_rows(path, np.array([0, 2]), np.zeros((1, t)))
    at_arc_length(path, cum, np.zeros(t))
    arc_lengths(path)
    arc_lengths_rows(path[None])
    project(path, cum, np.zeros((t, 2)))
    project_polyline(path, 0.5, 0.5)
    chain_task_points(path, cum, 0.5, 0.5, np.zeros(t))
