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
and only pairs whose boxes overlap in the same chunk reach the narrow phase. The loops over pairs
and steps are compiled (``conflict_kernels``, numba): a pair stops at its first conflicting step,
a step at the first stage that clears it. ``rect_gap`` and ``sat_gap`` stay in numpy, for callers
with many rectangles at once (the conflict zones; and as the tests' reference for the kernels).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner_node.coordination import conflict_kernels
from planner_node.numba_cache import f64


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

    @property
    def floor_m(self) -> float:
        """The gap a jam may close in to (``is_conflict``)."""
        return self.clearance_m + conflict_kernels.JAM_FLOOR_MARGIN_M

    def is_conflict(self, dist: np.ndarray, d0: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """Pair-steps that conflict: closer than ``gap_m`` and getting closer than at the start.

        A pair already closer than ``gap_m`` at the plan's start (a jam no plan can undo) may keep
        its gap, and may shrink by up to ``tolerance_m`` while still above ``floor_m`` (the
        clearance plus ``conflict_kernels.JAM_FLOOR_MARGIN_M``, 1 cm). Below the floor any shrink beyond
        float rounding (``conflict_kernels.SHRINK_ROUNDING_M``, 1e-6 m) is a conflict: otherwise the
        allowance ratchets down per query (each query measures from the gap the previous plan
        left; with the floor at the clearance and 1 mm of rounding, a creeping
        follower would end 5 cm inside the clearance after minutes of waiting).
        """
        shrinking = dist < d0 - self.tolerance_m
        below_floor = (dist < self.floor_m) & (dist < d0 - conflict_kernels.SHRINK_ROUNDING_M)
        return (dist < self.gap_m) & (shrinking | below_floor) & (steps >= 1)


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
    (1.7 m apart when both are straight) for 15 m, and blocked it.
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
        return conflict_kernels.tractrix(f64(xy), f64(h0), f64(length))
    d = np.diff(xy, axis=1)
    moving = np.hypot(d[..., 0], d[..., 1]) > min_move_m
    seg = np.arctan2(d[..., 1], d[..., 0])
    # forward fill: index of the last moving segment at or before each step (-1 = none)
    idx = np.where(moving, np.arange(t - 1)[None, :], -1)
    np.maximum.accumulate(idx, axis=1, out=idx)
    filled = np.take_along_axis(seg, np.maximum(idx, 0), axis=1)
    heading[:, 1:] = np.where(idx >= 0, filled, h0[:, None])
    return heading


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

    def row(self, i: int) -> Bodies:
        """Row i as a one-row view (no copy, unlike ``take``)."""
        return Bodies(self.centers[i:i + 1], self.radius[i:i + 1], self.corners[i:i + 1])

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
    """Disk cover and rectangle of every body: ``disks_per_vehicle`` disks on the axis at
    (k + 1/2) L / D behind the front bumper, corners front-left, front-right, rear-right, rear-left
    (for a heading pointing along +x: left is +y)."""
    f = f64
    n = np.shape(xy)[0]
    centers, radius, corners = conflict_kernels.body_disks(
        f(xy), f(heading_rad), f(np.broadcast_to(np.asarray(length_m, dtype=float), (n,))),
        f(np.broadcast_to(np.asarray(width_m, dtype=float), (n,))), int(disks_per_vehicle))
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
    lo, hi = conflict_kernels.chunk_boxes(f64(bodies.centers), f64(np.broadcast_to(pad, (bodies.n,))),
                                 int(chunk))
    return lo, hi, lo.shape[1]


def detect_conflicts(bodies: Bodies, model: FootprintModel, pair_mask: np.ndarray | None = None) -> Conflicts:
    """Every pair's first conflicting step, over all pairs (i < j) and horizon steps >= 1.

    ``pair_mask`` (n, n) bool, optional: only pairs marked True are checked.
    """
    n, t, d = bodies.centers.shape[:3]
    if n < 2 or t < 2:
        return _empty()
    lo, hi = chunk_boxes(bodies, model)
    f = f64
    mask = np.ones((1, 1), dtype=bool) if pair_mask is None else np.ascontiguousarray(pair_mask, dtype=bool)
    if pair_mask is not None and mask.shape != (n, n):
        raise ValueError(f"pair_mask has shape {mask.shape}, expected ({n}, {n})")
    ci, cj, step, dist, arg = conflict_kernels.detect_pairs(
        f(bodies.centers), f(bodies.radius), f(bodies.corners), lo, hi, mask, pair_mask is not None,
        int(model.chunk_steps), float(model.gap_m), float(model.clearance_m), float(model.tolerance_m))
    if ci.size == 0:
        return _empty()
    order = np.lexsort((cj, ci, step))
    ci, cj, step, dist, arg = ci[order], cj[order], step[order], dist[order], arg[order]
    return Conflicts(i=ci, j=cj, step=step, distance_m=dist, center_i=bodies.centers[ci, step, arg // d],
                     center_j=bodies.centers[cj, step, arg % d])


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
                            other_whole: tuple[np.ndarray, np.ndarray] | None = None,
                            rows: np.ndarray | None = None) -> np.ndarray:
    """``conflicts_against`` with precomputed ``chunk_boxes`` of both sides (and, optionally, the
    others' whole-horizon boxes: their chunk boxes' min / max over the chunks). The walk calls
    this a few thousand times per query with a handful of rows each: the compiled
    ``conflict_kernels.against`` does the same broad and narrow phases pair by pair, stopping at a pair's
    first conflicting step. ``rows`` (indices into ``others``): check only those, without copying
    them out; the result then has one column per entry of ``rows``."""
    sel = np.arange(others.n) if rows is None else np.asarray(rows, dtype=np.int64)
    m, c = cand.n, sel.shape[0]
    if m == 0 or c == 0:
        return np.zeros((m, c), dtype=bool)
    if sel.min() < 0 or sel.max() >= others.n:
        raise ValueError(f"rows must index the {others.n} others, got {sel.min()}..{sel.max()}")
    (a_lo, a_hi), (b_lo, b_hi) = cand_boxes, other_boxes
    b_glo, b_ghi = (b_lo.min(1), b_hi.max(1)) if other_whole is None else other_whole
    f = f64
    return against_rows(Bodies(f(cand.centers), f(cand.radius), f(cand.corners)), (f(a_lo), f(a_hi)),
                        Bodies(f(others.centers), f(others.radius), f(others.corners)), (f(b_lo), f(b_hi)),
                        model, (f(b_glo), f(b_ghi)), np.ascontiguousarray(sel))


def against_rows(cand: Bodies, cand_boxes: tuple[np.ndarray, np.ndarray], others: Bodies,
                 other_boxes: tuple[np.ndarray, np.ndarray], model: FootprintModel,
                 other_whole: tuple[np.ndarray, np.ndarray], rows: np.ndarray) -> np.ndarray:
    """``conflicts_against_boxes`` without its checks and conversions, for callers whose arrays
    are C-contiguous float64 already and whose ``rows`` (int64) are known to index ``others``:
    the walk makes a few thousand such calls per query, and the checks were a sixth of their
    time. (Another array type still gives the right answer; numba then compiles a variant.)"""
    return conflict_kernels.against(cand.centers, cand.radius, cand.corners, cand_boxes[0], cand_boxes[1],
                           others.centers, others.radius, others.corners, other_boxes[0], other_boxes[1],
                           other_whole[0], other_whole[1], rows, int(model.chunk_steps),
                           float(model.gap_m), float(model.clearance_m), float(model.tolerance_m))
