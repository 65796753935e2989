"""Vectorised conflict detection between planned trajectories: all pairs x all horizon steps.

Footprint model. A SUMO vehicle is an L x W rectangle whose reported position is the FRONT bumper
centre, its body extending backwards along the heading. A pair conflicts at a step when the gap
between the two rectangles is below ``clearance_m + margin_m`` (1.5 m + 0.1 m by default): exactly
the quantity the run metrics count as a gap violation (< 1.5 m), plus a margin.

Two stages keep it cheap. Each rectangle is covered by ``D`` disks (default 3) centred on the body
axis at (k + 1/2) * L / D behind the front bumper, radius r = hypot(L / (2D), W / 2), so disk
distance - r_i - r_j is a LOWER bound of the rectangle gap; only pair-steps where that bound is
below the clearance get the exact rectangle gap (separating axes for overlap, else the minimum
vertex-to-edge distance). The exact stage matters: side-by-side vehicles on adjacent 3.5 m lanes
are 1.7 m apart, which any disk cover of a 1.8 m wide body overestimates into a conflict.

Headings along a planned trajectory are a tractrix: the rear follows the front bumper (see
``trajectory_headings``), seeded by the vehicle's current heading; the plan's trajectories carry
exactly these headings to the executors, so checked and executed bodies coincide at every 0.1 s.

A pair already closer than the clearance at h = 0 (the current states: nothing can change them)
is only a conflict at a later step where its gap shrinks further (by more than ``tolerance_m``).

Broad phase: the horizon is cut into chunks of ``chunk_steps`` steps, each vehicle gets one
axis-aligned box per chunk (all its disks over the chunk); whole-horizon boxes prune pairs first,
and only pairs whose boxes overlap in the same chunk reach the narrow phase. Everything is numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FootprintModel:
    clearance_m: float = 1.5       # required executed gap between footprints
    margin_m: float = 0.1          # extra safety margin on top of the clearance
    disks_per_vehicle: int = 3
    chunk_steps: int = 8
    tolerance_m: float = 0.02

    def __post_init__(self) -> None:
        if self.clearance_m < 0 or self.margin_m < 0:
            raise ValueError("clearance_m and margin_m must be >= 0")
        if self.disks_per_vehicle < 1 or self.chunk_steps < 1:
            raise ValueError("disks_per_vehicle and chunk_steps must be >= 1")

    @property
    def gap_m(self) -> float:
        return self.clearance_m + self.margin_m

    def is_conflict(self, dist: np.ndarray, d0: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """Pair-steps that conflict: closer than ``gap_m`` and getting closer than at the start.

        A pair already closer than ``gap_m`` at the plan's start (a jam no plan can undo) may keep
        its gap, and may shrink by up to ``tolerance_m`` while still above ``clearance_m`` (the
        margin). Below ``clearance_m`` any shrink beyond rounding (1 mm) is a conflict: otherwise
        the allowance ratchets down by ``tolerance_m`` per query (each query measures from the gap
        the previous plan left).
        """
        shrinking = dist < d0 - self.tolerance_m
        below_clearance = (dist < self.clearance_m) & (dist < d0 - 1e-3)
        return (dist < self.gap_m) & (shrinking | below_clearance) & (steps >= 1)


TRAIL_FRACTION = 0.6    # the trailing point of the tractrix headings, as a fraction of the length


def trajectory_headings(xy: np.ndarray, start_heading_rad: np.ndarray, length_m: np.ndarray | None = None,
                        min_move_m: float = 1e-3) -> np.ndarray:
    """(n, T) body heading at each point of front-bumper trajectories ``xy`` (n, T, 2).

    With ``length_m`` (n,) the rear follows the front (a tractrix, as a car's rear axle trails its
    front): a trailing point starts ``TRAIL_FRACTION`` x ``length_m`` (about a passenger car's
    wheelbase) behind the front along the start heading and, at each step, the body points from
    the previous trailing point to the new front point. A sideways step of the front by e turns
    the body by about e / (0.6 L) and leaves the rear where it was, whereas the
    direction of the step itself (without ``length_m``: direction of arrival, held while standing)
    turns the body by atan(e / step) and swings the rear by about L times that: a creeping vehicle
    whose plan drifts by millimetres would swing its rear by centimetres towards its neighbour.
    The trailing distance is the wheelbase rather than the whole length because the body's
    off-tracking after a turn decays over about that distance: with the whole 5 m, the rear of a
    car leaving a left turn stayed within 1.6 m of a car waiting on the adjacent opposite lane
    (1.7 m apart when both are straight) for 15 m, and blocked it (session 3).
    """
    xy = np.asarray(xy, dtype=float)
    n, t = xy.shape[:2]
    heading = np.empty((n, t))
    h0 = np.broadcast_to(np.asarray(start_heading_rad, dtype=float), (n,))
    heading[:, 0] = h0
    if t == 1:
        return heading
    if length_m is not None:
        length = np.broadcast_to(np.asarray(length_m, dtype=float) * TRAIL_FRACTION, (n,))
        if n <= 4:      # the fallback's one-vehicle calls: plain floats beat numpy's per-call overhead
            for i in range(n):
                heading[i] = _tractrix_row(xy[i], float(h0[i]), float(length[i]))
            return heading
        x, y = xy[..., 0], xy[..., 1]
        rx, ry = x[:, 0] - length * np.cos(h0), y[:, 0] - length * np.sin(h0)
        prev = h0.copy()
        for k in range(1, t):
            dx, dy = x[:, k] - rx, y[:, k] - ry
            hk = np.where(dx * dx + dy * dy > 1e-18, np.arctan2(dy, dx), prev)
            rx, ry = x[:, k] - length * np.cos(hk), y[:, k] - length * np.sin(hk)
            heading[:, k] = hk
            prev = hk
        return heading
    d = np.diff(xy, axis=1)
    moving = np.hypot(d[..., 0], d[..., 1]) > min_move_m
    seg = np.arctan2(d[..., 1], d[..., 0])
    # forward fill: index of the last moving segment at or before each step (-1 = none)
    idx = np.where(moving, np.arange(t - 1)[None, :], -1)
    np.maximum.accumulate(idx, axis=1, out=idx)
    filled = np.take_along_axis(seg, np.maximum(idx, 0), axis=1)
    heading[:, 1:] = np.where(idx >= 0, filled, h0[:, None])
    return heading


def _tractrix_row(xy: np.ndarray, h0: float, length: float) -> list[float]:
    pts = xy.tolist()
    rx, ry = pts[0][0] - length * math.cos(h0), pts[0][1] - length * math.sin(h0)
    out = [h0]
    h = h0
    for px, py in pts[1:]:
        dx, dy = px - rx, py - ry
        if dx * dx + dy * dy > 1e-18:
            h = math.atan2(dy, dx)
        rx, ry = px - length * math.cos(h), py - length * math.sin(h)
        out.append(h)
    return out


@dataclass(frozen=True, eq=False)
class Bodies:
    """Every vehicle at every step: disk cover (n, T, D, 2) + radius (n,), rectangle corners (n, T, 4, 2)."""

    centers: np.ndarray
    radius: np.ndarray
    corners: np.ndarray

    @property
    def n(self) -> int:
        return int(self.centers.shape[0])

    def take(self, idx) -> Bodies:
        idx = np.atleast_1d(np.asarray(idx, dtype=int))
        return Bodies(self.centers[idx], self.radius[idx], self.corners[idx])

    def head(self, k: int) -> Bodies:
        return Bodies(self.centers[:k], self.radius[:k], self.corners[:k])

    @staticmethod
    def concat(parts: list[Bodies]) -> Bodies:
        return Bodies(np.concatenate([p.centers for p in parts]), np.concatenate([p.radius for p in parts]),
                      np.concatenate([p.corners for p in parts]))

    @staticmethod
    def empty_like(b: Bodies, n: int) -> Bodies:
        t, d = b.centers.shape[1:3]
        return Bodies(np.zeros((n, t, d, 2)), np.zeros(n), np.zeros((n, t, 4, 2)))


def body_disks(xy: np.ndarray, heading_rad: np.ndarray, length_m: np.ndarray, width_m: np.ndarray,
               disks_per_vehicle: int = 3) -> Bodies:
    xy = np.asarray(xy, dtype=float)
    length = np.asarray(length_m, dtype=float)
    width = np.asarray(width_m, dtype=float)
    d = disks_per_vehicle
    offsets = (np.arange(d) + 0.5)[None, :] * (length[:, None] / d)             # (n, D) behind the front
    u = np.stack([np.cos(heading_rad), np.sin(heading_rad)], axis=-1)           # (n, T, 2)
    centers = xy[:, :, None, :] - u[:, :, None, :] * offsets[:, None, :, None]
    radius = np.hypot(length / (2 * d), width / 2)
    nrm = np.stack([-u[..., 1], u[..., 0]], axis=-1) * (width / 2)[:, None, None]
    rear = xy - u * length[:, None, None]
    corners = np.stack([xy + nrm, xy - nrm, rear - nrm, rear + nrm], axis=2)   # (n, T, 4, 2)
    return Bodies(centers=centers, radius=radius, corners=corners)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _point_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    ap = p - a
    u = np.clip(_dot(ap, ab) / np.maximum(_dot(ab, ab), 1e-12), 0.0, 1.0)
    dx = ap[..., 0] - u * ab[..., 0]
    dy = ap[..., 1] - u * ab[..., 1]
    return np.sqrt(dx * dx + dy * dy)


def sat_gap(ca: np.ndarray, cb: np.ndarray) -> np.ndarray:
    """Largest separation of the projections on the four edge normals: a lower bound of the gap
    (exact for parallel rectangles side by side or in line); <= 0 when they overlap. All four
    axes in one set of array operations (the walk calls this thousands of times per query)."""
    e = np.stack([ca[..., 1, :] - ca[..., 0, :], ca[..., 3, :] - ca[..., 0, :],
                  cb[..., 1, :] - cb[..., 0, :], cb[..., 3, :] - cb[..., 0, :]], axis=-2)   # (..., 4, 2)
    e = e / np.maximum(np.sqrt(_dot(e, e)), 1e-12)[..., None]
    pa = _dot(ca[..., None, :, :], e[..., :, None, :])          # (..., axis, corner)
    pb = _dot(cb[..., None, :, :], e[..., :, None, :])
    return np.maximum(pb.min(-1) - pa.max(-1), pa.min(-1) - pb.max(-1)).max(-1)


_NEXT_CORNER = np.array([1, 2, 3, 0])


def rect_gap(ca: np.ndarray, cb: np.ndarray, sat: np.ndarray | None = None) -> np.ndarray:
    """Exact gap between rectangles given by corners (..., 4, 2) in order; 0 when they overlap.
    ``sat``: their ``sat_gap``, when the caller has it already."""
    separated = (sat_gap(ca, cb) if sat is None else sat) > 0
    a_next = ca[..., _NEXT_CORNER, :]
    b_next = cb[..., _NEXT_CORNER, :]
    d_ab = _point_segment(ca[..., :, None, :], cb[..., None, :, :], b_next[..., None, :, :])
    d_ba = _point_segment(cb[..., :, None, :], ca[..., None, :, :], a_next[..., None, :, :])
    dist = np.minimum(d_ab.min(axis=(-1, -2)), d_ba.min(axis=(-1, -2)))
    return np.where(separated, dist, 0.0)


@dataclass(frozen=True, eq=False)
class Conflicts:
    """First conflict of each conflicting pair (i < j), sorted by step then pair."""

    i: np.ndarray          # (m,) int
    j: np.ndarray          # (m,) int
    step: np.ndarray       # (m,) int, first conflicting step
    distance_m: np.ndarray  # (m,) footprint gap at that step
    center_i: np.ndarray   # (m, 2) i's disk involved, at that step
    center_j: np.ndarray   # (m, 2)

    @property
    def count(self) -> int:
        return int(self.i.shape[0])

    def vehicles(self) -> np.ndarray:
        return np.unique(np.concatenate([self.i, self.j]))


def _empty() -> Conflicts:
    z = np.zeros(0, dtype=int)
    return Conflicts(z, z, z, np.zeros(0), np.zeros((0, 2)), np.zeros((0, 2)))


def _chunk_boxes(bodies: Bodies, chunk: int, pad: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    n, t = bodies.centers.shape[:2]
    n_chunks = -(-t // chunk)
    padded = np.concatenate(
        [bodies.centers, np.repeat(bodies.centers[:, -1:], n_chunks * chunk - t, axis=1)], axis=1
    )
    c = padded.reshape(n, n_chunks, chunk * padded.shape[2], 2)
    lo = c.min(axis=2) - pad[:, None, None]
    hi = c.max(axis=2) + pad[:, None, None]
    return lo, hi, n_chunks


def _box_overlap(a_lo: np.ndarray, a_hi: np.ndarray, b_lo: np.ndarray, b_hi: np.ndarray) -> np.ndarray:
    """(n, m, ...) overlap of boxes a (n, ..., 2) and b (m, ..., 2), one comparison per axis and side."""
    out = a_lo[:, None, ..., 0] <= b_hi[None, :, ..., 0]
    out &= b_lo[None, :, ..., 0] <= a_hi[:, None, ..., 0]
    out &= a_lo[:, None, ..., 1] <= b_hi[None, :, ..., 1]
    out &= b_lo[None, :, ..., 1] <= a_hi[:, None, ..., 1]
    return out


def _narrow(bodies_a: Bodies, bodies_b: Bodies, ia: np.ndarray, ib: np.ndarray, steps: np.ndarray,
            gap_m: float):
    """Gap for pairs (ia[m] of a, ib[m] of b) at steps (m, s).

    Returns (gap (m, s), closest disk pair index (m, s), disk centres of a and b (m, s, D, 2)).
    The gap is exact wherever the disk lower bound is below ``gap_m``, the lower bound elsewhere.
    """
    ca = bodies_a.centers[ia[:, None], steps]            # (m, s, D, 2)
    cb = bodies_b.centers[ib[:, None], steps]
    dx = ca[:, :, :, None, 0] - cb[:, :, None, :, 0]     # (m, s, D, D)
    dy = ca[:, :, :, None, 1] - cb[:, :, None, :, 1]
    flat = np.sqrt(dx * dx + dy * dy).reshape(ca.shape[0], ca.shape[1], -1)
    arg = flat.argmin(-1)
    radii = (bodies_a.radius[ia] + bodies_b.radius[ib])[:, None]
    lower = np.take_along_axis(flat, arg[..., None], -1)[..., 0] - radii
    gap = lower.copy()
    need = np.nonzero(lower < gap_m)
    if need[0].size:
        ra = bodies_a.corners[ia[need[0]], steps[need]]
        rb = bodies_b.corners[ib[need[0]], steps[need]]
        sat = sat_gap(ra, rb)                       # tighter lower bound, cheap
        gap[need] = np.maximum(lower[need], sat)
        exact = sat < gap_m
        if exact.any():
            gap[need[0][exact], need[1][exact]] = rect_gap(ra[exact], rb[exact], sat[exact])
    return gap, arg, ca, cb


def _narrow_with_start(bodies_a: Bodies, bodies_b: Bodies, ia: np.ndarray, ib: np.ndarray, steps: np.ndarray,
                       gap_m: float):
    """``_narrow`` at ``steps`` and at step 0 (the current states) in one pass:
    (gap (m, s), gap at step 0 (m, 1), disk pair index, disk centres of a and b)."""
    both = np.concatenate([np.zeros((steps.shape[0], 1), dtype=steps.dtype), steps], axis=1)
    gap, arg, ca, cb = _narrow(bodies_a, bodies_b, ia, ib, both, gap_m)
    return gap[:, 1:], gap[:, :1], arg[:, 1:], ca[:, 1:], cb[:, 1:]


def detect_conflicts(bodies: Bodies, model: FootprintModel, pair_mask: np.ndarray | None = None) -> Conflicts:
    """Every pair's first conflicting step, over all pairs (i < j) and horizon steps >= 1.

    ``pair_mask`` (n, n) bool, optional: only pairs marked True are checked.
    """
    n, t, d = bodies.centers.shape[:3]
    if n < 2 or t < 2:
        return _empty()
    r = bodies.radius
    gap = model.gap_m
    lo, hi, _ = _chunk_boxes(bodies, model.chunk_steps, r + gap / 2)
    # whole-horizon boxes first (n x n), then per-chunk boxes for the surviving pairs only
    g_lo, g_hi = lo.min(axis=1), hi.max(axis=1)
    overall = _box_overlap(g_lo, g_hi, g_lo, g_hi)
    overall &= np.triu(np.ones((n, n), dtype=bool), k=1)
    if pair_mask is not None:
        overall &= np.asarray(pair_mask, dtype=bool)
    pi, pj = np.nonzero(overall)
    per_chunk = (
        (lo[pi, :, 0] <= hi[pj, :, 0]) & (lo[pj, :, 0] <= hi[pi, :, 0])
        & (lo[pi, :, 1] <= hi[pj, :, 1]) & (lo[pj, :, 1] <= hi[pi, :, 1])
    )
    rows, cc = np.nonzero(per_chunk)
    ci, cj = pi[rows], pj[rows]
    if ci.size == 0:
        return _empty()
    steps = np.minimum(cc[:, None] * model.chunk_steps + np.arange(model.chunk_steps)[None, :], t - 1)
    dist, d0, arg, ca, cb = _narrow_with_start(bodies, bodies, ci, cj, steps, gap)
    bad = model.is_conflict(dist, d0, steps)
    rows = np.nonzero(bad.any(axis=1))[0]
    if rows.size == 0:
        return _empty()
    first = bad[rows].argmax(axis=1)
    cand_step = steps[rows, first]
    cand_i, cand_j = ci[rows], cj[rows]
    # one entry per pair: the earliest step over all its chunks
    order = np.lexsort((cand_step, cand_j, cand_i))
    keys = cand_i[order] * n + cand_j[order]
    keep = order[np.concatenate([[True], keys[1:] != keys[:-1]])]
    a = arg[rows[keep], first[keep]]
    m_rows = rows[keep]
    fk = first[keep]
    center_i = ca[m_rows, fk, a // d]
    center_j = cb[m_rows, fk, a % d]
    out_order = np.lexsort((cand_j[keep], cand_i[keep], cand_step[keep]))
    sel = keep[out_order]
    return Conflicts(
        i=cand_i[sel], j=cand_j[sel], step=cand_step[sel], distance_m=dist[m_rows, fk][out_order],
        center_i=center_i[out_order], center_j=center_j[out_order],
    )


def conflicts_against(cand: Bodies, others: Bodies, model: FootprintModel) -> np.ndarray:
    """(m, c) bool: candidate row a conflicts with other b at some step >= 1.

    Pairs already closer than the clearance at h = 0 (the current states) only conflict where their
    gap shrinks further. Same broad phase as ``detect_conflicts`` (whole horizon, then chunks).
    """
    if cand.n == 0 or others.n == 0:
        return np.zeros((cand.n, others.n), dtype=bool)
    return conflicts_against_boxes(cand, chunk_boxes(cand, model), others, chunk_boxes(others, model), model)


def chunk_boxes(bodies: Bodies, model: FootprintModel) -> tuple[np.ndarray, np.ndarray]:
    """Per-chunk boxes (n, n_chunks, 2) lo/hi, padded by radius + half the gap (reusable)."""
    lo, hi, _ = _chunk_boxes(bodies, model.chunk_steps, bodies.radius + model.gap_m / 2)
    return lo, hi


def conflicts_against_boxes(cand: Bodies, cand_boxes: tuple[np.ndarray, np.ndarray], others: Bodies,
                            other_boxes: tuple[np.ndarray, np.ndarray], model: FootprintModel,
                            other_whole: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """``conflicts_against`` with precomputed ``chunk_boxes`` of both sides (and, optionally, the
    others' whole-horizon boxes: their chunk boxes' min / max over the chunks)."""
    m, t = cand.centers.shape[:2]
    c = others.n
    out = np.zeros((m, c), dtype=bool)
    if m == 0 or c == 0:
        return out
    gap = model.gap_m
    (a_lo, a_hi), (b_lo, b_hi) = cand_boxes, other_boxes
    b_glo, b_ghi = (b_lo.min(1), b_hi.max(1)) if other_whole is None else other_whole
    ov = _box_overlap(a_lo.min(1), a_hi.max(1), b_glo, b_ghi)
    pa, pb = np.nonzero(ov)
    if pa.size == 0:
        return out
    per_chunk = (
        (a_lo[pa, :, 0] <= b_hi[pb, :, 0]) & (b_lo[pb, :, 0] <= a_hi[pa, :, 0])
        & (a_lo[pa, :, 1] <= b_hi[pb, :, 1]) & (b_lo[pb, :, 1] <= a_hi[pa, :, 1])
    )
    rows, cc = np.nonzero(per_chunk)
    if rows.size == 0:
        return out
    ia, ib = pa[rows], pb[rows]
    steps = np.minimum(cc[:, None] * model.chunk_steps + np.arange(model.chunk_steps)[None, :], t - 1)
    dist, d0, _, _, _ = _narrow_with_start(cand, others, ia, ib, steps, gap)
    bad = model.is_conflict(dist, d0, steps).any(axis=1)
    out[ia[bad], ib[bad]] = True
    return out


def first_conflict_against(cand: Bodies, others: Bodies, model: FootprintModel) -> np.ndarray:
    """For each candidate row, the index (into ``others``) of a conflicting other, or -1 when clear."""
    mat = conflicts_against(cand, others, model)
    if mat.shape[1] == 0:
        return np.full(mat.shape[0], -1, dtype=int)
    return np.where(mat.any(axis=1), mat.argmax(axis=1), -1)
