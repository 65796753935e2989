"""Reference polylines: from an ``IntersectionMap`` lane chain, by arc length, and synthetic layouts.

A *reference path* is an ``(N, 2)`` float array of world positions (metres) along which a vehicle
drives: the centerlines of its lane chain (approach lane, junction-internal lane(s), exit lane)
concatenated, consecutive duplicates removed. Everything downstream (training data, conditioning,
the lane cost of eq. 19) only sees such polylines, so SUMO nets and the synthetic layouts below are
interchangeable.

- ``reference_path(imap, lane_chain)``: the polyline of a chain of lane ids.
- ``route_lane_chain(imap, lane_id, route_edges, route_index)``: the chain from a vehicle's current
  lane onward through the junction to the exit lane of its route.
- ``resample_by_arc_length(path, ds_m)`` / ``points_at_arc_lengths(path, s_m)``: vectorised arc-length
  parametrisation (straight extrapolation before the start and beyond the end).
- ``synthetic_movements(...)``: movement polylines of a 4-leg junction with straight lines and
  circular-arc turns, for training and held-out evaluation layouts without SUMO.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dsip_ros.types import IntersectionMap


class PathError(ValueError):
    """A lane chain or polyline that cannot be turned into a reference path."""


def clean_polyline(points: np.ndarray | Sequence[Sequence[float]], *, min_step_m: float = 1e-6) -> np.ndarray:
    """Return ``points`` as an (N, 2) float array without consecutive duplicates; N >= 2 required."""
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise PathError(f"a polyline must be (N, 2), got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise PathError("a polyline contains NaN or inf")
    if len(pts) == 0:
        raise PathError("a polyline needs at least 2 distinct points, got none")
    keep = np.ones(len(pts), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(pts, axis=0), axis=1) > min_step_m
    pts = pts[keep]
    if len(pts) < 2:
        raise PathError("a polyline needs at least 2 distinct points")
    return pts


def arc_lengths(path: np.ndarray) -> np.ndarray:
    """Cumulative arc length at every vertex, starting at 0."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(seg)])


def points_at_arc_lengths(path: np.ndarray, s_m: np.ndarray) -> np.ndarray:
    """Positions at arc lengths ``s_m`` (any shape) along ``path``; straight extrapolation outside."""
    path = np.asarray(path, dtype=float)
    s_all = arc_lengths(path)
    s = np.asarray(s_m, dtype=float)
    flat = s.reshape(-1)
    idx = np.clip(np.searchsorted(s_all, flat, side="right") - 1, 0, len(path) - 2)
    seg_len = s_all[idx + 1] - s_all[idx]
    u = (flat - s_all[idx]) / seg_len  # may be <0 or >1 on the end segments: extrapolation
    pts = path[idx] + u[:, None] * (path[idx + 1] - path[idx])
    return pts.reshape((*s.shape, 2))


def headings_at_arc_lengths(path: np.ndarray, s_m: np.ndarray) -> np.ndarray:
    """Tangent heading (rad, CCW from +x) of the segment that holds each arc length."""
    s_all = arc_lengths(path)
    s = np.asarray(s_m, dtype=float)
    idx = np.clip(np.searchsorted(s_all, s.reshape(-1), side="right") - 1, 0, len(path) - 2)
    d = path[idx + 1] - path[idx]
    return np.arctan2(d[:, 1], d[:, 0]).reshape(s.shape)


def resample_by_arc_length(path: np.ndarray, ds_m: float) -> np.ndarray:
    """Points every ``ds_m`` metres from the start to the end of ``path`` (end point included)."""
    if not (ds_m > 0 and math.isfinite(ds_m)):
        raise ValueError(f"ds_m must be a positive finite number, got {ds_m}")
    path = clean_polyline(path)
    total = arc_lengths(path)[-1]
    n = max(2, math.ceil(total / ds_m) + 1)
    return points_at_arc_lengths(path, np.linspace(0.0, total, n))


def project_onto_path(path: np.ndarray, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Arc length and signed lateral offset (left positive) of the nearest path point for each xy (M, 2)."""
    path = np.asarray(path, dtype=float)
    xy = np.atleast_2d(np.asarray(xy, dtype=float))
    a = path[:-1]
    d = path[1:] - path[:-1]
    seg_len2 = np.maximum(np.sum(d * d, axis=1), 1e-12)
    rel = xy[:, None, :] - a[None, :, :]
    u = np.clip(np.sum(rel * d[None], axis=2) / seg_len2[None], 0.0, 1.0)
    foot = a[None] + u[..., None] * d[None]
    dist2 = np.sum((xy[:, None, :] - foot) ** 2, axis=2)
    k = np.argmin(dist2, axis=1)
    rows = np.arange(len(xy))
    s_all = arc_lengths(path)
    s = s_all[k] + u[rows, k] * np.sqrt(seg_len2[k])
    rel_k = xy - foot[rows, k]
    cross = d[k, 0] * rel_k[:, 1] - d[k, 1] * rel_k[:, 0]
    lateral = np.sign(cross) * np.sqrt(dist2[rows, k])
    return s, lateral


def reference_path(imap: IntersectionMap, lane_chain: Sequence[str]) -> np.ndarray:
    """The polyline (N, 2) of a chain of lane ids of ``imap`` (centerlines concatenated)."""
    if len(lane_chain) == 0:
        raise PathError("reference_path needs at least one lane id")
    parts = []
    for lane_id in lane_chain:
        try:
            lane = imap.lane(lane_id)
        except KeyError as exc:
            raise PathError(f"lane {lane_id!r} of the chain is not in map {imap.network_id!r}") from exc
        parts.append(np.asarray(lane.centerline_xy_m, dtype=float).reshape(-1, 2))
    return clean_polyline(np.concatenate(parts, axis=0), min_step_m=0.05)


def route_lane_chain(
    imap: IntersectionMap, lane_id: str, route_edges: Sequence[str], route_index: int = 0
) -> tuple[str, ...]:
    """Lane chain from ``lane_id`` onward along ``route_edges[route_index + 1:]``, through internal lanes.

    From a normal lane, the successor taken is the first one in ``allowed_next_lanes`` order whose
    internal lanes (ids starting with ``":"``) lead to a lane of the next route edge. An internal
    start lane is followed to the next normal lane. Stops at the end of the route or where no
    successor fits (the chain so far is returned).
    """
    lanes = {lane.lane_id: lane for lane in imap.lanes}
    if lane_id not in lanes:
        raise PathError(f"lane {lane_id!r} is not in map {imap.network_id!r}")

    def through_internal(first: str) -> list[str] | None:
        """[first, ..., normal lane] following internal lanes; None on a dead end or a cycle."""
        seq = [first]
        while seq[-1].startswith(":"):
            cur = lanes.get(seq[-1])
            if cur is None or not cur.allowed_next_lanes or len(seq) > 16:
                return None
            seq.append(cur.allowed_next_lanes[0])
        return seq if seq[-1] in lanes else None

    chain = [lane_id]
    if lane_id.startswith(":"):
        seq = through_internal(lane_id)
        if seq is None:
            return tuple(chain)
        chain = seq
    remaining = list(route_edges[route_index + 1:])
    if remaining and lanes[chain[-1]].edge_id == remaining[0]:
        remaining.pop(0)
    while remaining:
        current = lanes[chain[-1]]
        step = None
        for cand in current.allowed_next_lanes:
            seq = through_internal(cand)
            if seq is not None and lanes[seq[-1]].edge_id == remaining[0]:
                step = seq
                break
        if step is None:
            break
        chain.extend(step)
        remaining.pop(0)
    return tuple(chain)


# --- synthetic 4-leg junctions -------------------------------------------------------------------


@dataclass(frozen=True)
class SyntheticLayout:
    """A synthetic 4-leg junction: straight approaches, circular-arc turns inside the junction box."""

    lanes_per_direction: int = 2
    lane_width_m: float = 3.2
    approach_length_m: float = 200.0
    rotation_rad: float = 0.0
    corner_margin_m: float = 2.0  # extra junction half-size beyond the road half-width

    def __post_init__(self) -> None:
        if not 1 <= self.lanes_per_direction <= 8:
            raise ValueError(f"lanes_per_direction must be in 1..8, got {self.lanes_per_direction}")
        if not (self.lane_width_m > 0 and self.approach_length_m > 0):
            raise ValueError("lane width and approach length must be positive")


def _arc(p0: np.ndarray, h0: float, p1: np.ndarray, n: int) -> np.ndarray:
    """Circular arc from p0 (heading h0) to p1; a straight line when the chord is along h0."""
    t = np.array([math.cos(h0), math.sin(h0)])
    chord = p1 - p0
    left = np.array([-t[1], t[0]])
    lat = float(chord @ left)
    if abs(lat) < 1e-9:
        return p0 + np.linspace(0, 1, n)[:, None] * chord[None]
    radius = float(chord @ chord) / (2.0 * lat)  # signed: >0 turns left
    centre = p0 + radius * left
    a0 = math.atan2(p0[1] - centre[1], p0[0] - centre[0])
    a1 = math.atan2(p1[1] - centre[1], p1[0] - centre[0])
    da = (a1 - a0 + math.pi) % (2 * math.pi) - math.pi
    ang = a0 + np.linspace(0, 1, n) * da
    r = abs(radius)
    return centre[None] + r * np.stack([np.cos(ang), np.sin(ang)], axis=1)


def synthetic_movements(layout: SyntheticLayout) -> list[tuple[str, np.ndarray]]:
    """(name, polyline) of every movement of the layout: right from lane 0, left from the leftmost
    lane, straight from the middle lanes (one lane serves all with 1 lane per direction).

    Each polyline: approach (``approach_length_m``) -> junction arc -> exit (``approach_length_m``).
    Right-hand traffic; the approach from the south drives north (+y) before rotation.
    """
    n = layout.lanes_per_direction
    w = layout.lane_width_m
    half = n * w + layout.corner_margin_m  # junction box half-size
    out: list[tuple[str, np.ndarray]] = []
    rot = layout.rotation_rad
    for leg in range(4):
        base = leg * math.pi / 2 + rot  # heading of vehicles entering from this leg
        c, s_ = math.cos(base), math.sin(base)
        fwd = np.array([c, s_])
        right = np.array([s_, -c])

        def lane_offset(i: int) -> float:
            return (i + 0.5) * w  # lane i (0 = rightmost) centre, to the right of the road centre

        movements: list[tuple[str, int, int]] = []  # (kind, entry lane, exit lane)
        for i in range(n):
            kinds = []
            if n == 1:
                kinds = ["right", "straight", "left"]
            elif n == 2:
                kinds = ["right", "straight"] if i == 0 else ["straight", "left"]
            else:
                kinds = ["right"] if i == 0 else (["left"] if i == n - 1 else ["straight"])
            for kind in kinds:
                exit_lane = i if kind == "straight" else (0 if kind == "right" else n - 1)
                movements.append((kind, i, exit_lane))
        for kind, i, j in movements:
            entry_end = -half * fwd + lane_offset(i) * right
            entry_start = entry_end - layout.approach_length_m * fwd
            if kind == "straight":
                out_dir = fwd
            elif kind == "right":
                out_dir = right
            else:
                out_dir = -right
            out_right = np.array([out_dir[1], -out_dir[0]])
            exit_start = half * out_dir + lane_offset(j) * out_right
            exit_end = exit_start + layout.approach_length_m * out_dir
            if kind == "straight":
                mid = entry_end + np.linspace(0, 1, 12)[:, None] * (exit_start - entry_end)[None]
            else:
                # arc tangent to the entry: pull exit_start onto the circle through a short straight part
                h0 = math.atan2(fwd[1], fwd[0])
                lat = float((exit_start - entry_end) @ (-right))
                lon = float((exit_start - entry_end) @ fwd)
                r = min(abs(lat), abs(lon))
                arc_start = entry_end + (lon - r) * fwd
                arc_end = arc_start + r * fwd + math.copysign(r, lat) * (-right)
                arc = _arc(arc_start, h0, arc_end, 24)
                tail = arc_end + np.linspace(0, 1, 4)[1:, None] * (exit_start - arc_end)[None]
                mid = np.concatenate([entry_end[None], arc, tail])
            enter = entry_start + np.linspace(0, 1, 21)[:, None] * (entry_end - entry_start)[None]
            leave = exit_start + np.linspace(0, 1, 21)[:, None] * (exit_end - exit_start)[None]
            poly = clean_polyline(np.concatenate([enter, mid, leave]), min_step_m=1e-3)
            out.append((f"leg{leg}_{kind}_l{i}", poly))
    return out
