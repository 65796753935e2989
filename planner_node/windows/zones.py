"""The conflict zones of a junction: where two movements come within the footprint gap.

A **movement** is one way through the junction: incoming lane, the junction-internal lane(s),
outgoing lane (``Movement``). For every pair of movements that do not share their incoming lane
(those are ordered by car-following), ``ZoneTable`` finds the **conflict zone**: on each movement,
the first and last front-bumper position (arc length from the junction entry, ``u``) at which a
nominal body on it comes within the footprint gap of a body anywhere on the other movement. A
body whose front is before ``in`` or past ``out`` is never in the other's way. A movement's stop
line lies ``hold_margin_m`` before its first zone (standing there it is in nobody's way); past
``clear_u_m`` a vehicle has cleared every zone of its movement and its whole body has left the
junction. Geometry is sampled every ``spacing_m`` and widened by one sample on each side; bodies
are the nominal ``body_length_m`` x ``body_width_m``. The windows (``planner_node.windows``) are
booked on these zones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner_node.coordination.conflicts import rect_gap, trajectory_headings
from planner_node.intake.confirmation import MapIndex, at_arc_length, project

TRACTRIX_STEP_M = 0.5        # front positions the zone bodies' headings are integrated over


@dataclass(frozen=True)
class ZoneSettings:
    gap_m: float = 1.6              # footprint gap the zones keep (clearance + safety margin)
    zone_margin_m: float = 0.0      # on top of the gap (adjacent parallel lanes are 1.7 m apart)
    body_length_m: float = 5.0
    body_width_m: float = 1.8
    spacing_m: float = 0.5          # positions sampled along each movement (zones widened by one)
    approach_m: float = 20.0        # zones are searched from this far before the junction entry
    hold_margin_m: float = 0.5      # a movement's stop line lies this far before its first zone

    def __post_init__(self) -> None:
        for name in ("gap_m", "body_length_m", "body_width_m", "spacing_m", "approach_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"ZoneSettings.{name} must be positive and finite, got {v}")
        for name in ("zone_margin_m", "hold_margin_m"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"ZoneSettings.{name} must be >= 0 and finite, got {v}")


@dataclass(frozen=True, eq=False)
class Movement:
    lanes: tuple[str, ...]     # incoming lane, internal lane(s), outgoing lane
    path_xy_m: np.ndarray      # their centerlines joined
    cum_m: np.ndarray
    entry_s_m: float           # arc length where the first internal lane starts
    exit_s_m: float            # arc length where the last internal lane ends

    @property
    def exit_u_m(self) -> float:
        return self.exit_s_m - self.entry_s_m

    def progress_m(self, xy: np.ndarray) -> float:
        """``u`` of a point: its arc length along the movement, from the junction entry."""
        return project(self.path_xy_m, np.asarray(xy, dtype=float))[0] - self.entry_s_m


def _join(parts: list[np.ndarray]) -> np.ndarray:
    arr = np.concatenate(parts)
    keep = np.concatenate([[True], np.hypot(*np.diff(arr, axis=0).T) > 1e-6])
    return arr[keep]


def movements_of(index: MapIndex) -> list[Movement]:
    """Every incoming lane -> internal lane(s) -> outgoing lane of the map."""
    out: list[Movement] = []
    for lane_id, lane in index.lanes.items():
        if lane_id.startswith(":"):
            continue
        stack = [(lane_id, nxt) for nxt in lane.allowed_next_lanes if nxt.startswith(":")]
        paths: list[tuple[str, ...]] = [(lane_id, nxt) for _, nxt in stack]
        while paths:
            chain = paths.pop()
            last = index.lanes.get(chain[-1])
            if last is None or len(chain) > 10:
                continue
            if not chain[-1].startswith(":"):
                out.append(_movement(index, chain))
                continue
            paths.extend((*chain, nxt) for nxt in last.allowed_next_lanes if nxt in index.lanes)
    out.sort(key=lambda m: m.lanes)
    return out


def _movement(index: MapIndex, lanes: tuple[str, ...]) -> Movement:
    parts = [index.centerlines[lid] for lid in lanes]
    lengths = [float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0 for p in parts]
    path = _join(parts)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    entry = lengths[0]
    exit_ = sum(lengths[:-1])
    return Movement(lanes=lanes, path_xy_m=path, cum_m=cum, entry_s_m=entry, exit_s_m=exit_)


CURVE_LATERAL_MPS2 = 4.0     # curve speed sqrt(a R) through the junction (the prior's training rule)


def _cruise_mps(index: MapIndex, m: Movement) -> float:
    """Speed through the junction: the road's limit, or sqrt(a R) on the mean radius of its turn."""
    limit = max(index.lanes[lid].speed_limit_mps for lid in m.lanes)
    inner = m.path_xy_m[(m.cum_m >= m.entry_s_m - 1e-6) & (m.cum_m <= m.exit_s_m + 1e-6)]
    if len(inner) < 3:
        return float(limit)
    d = np.diff(inner, axis=0)
    turn = abs(float(np.unwrap(np.arctan2(d[:, 1], d[:, 0]))[-1] - np.arctan2(d[0, 1], d[0, 0])))
    if turn < 0.1:
        return float(limit)
    radius = (m.exit_s_m - m.entry_s_m) / turn
    return float(min(limit, math.sqrt(CURVE_LATERAL_MPS2 * radius)))


def _bodies(m: Movement, u: np.ndarray, settings: ZoneSettings) -> np.ndarray:
    """(N, 4, 2) corners of the nominal body with its front at each ``u`` (ascending, evenly spaced),
    headed as the planner heads its bodies: the rear trails the front (``trajectory_headings``,
    a tractrix), started straight on the incoming lane ``body_length_m`` before ``u[0]``, so the
    off-tracking of the rear through and out of a turn is in the zones."""
    step = min(TRACTRIX_STEP_M, settings.spacing_m)
    lead = np.arange(u[0] - settings.body_length_m, u[0], step)
    dense = np.concatenate([lead, np.arange(u[0], u[-1] + 1e-9, step)])
    front = at_arc_length(m.path_xy_m, m.cum_m, m.entry_s_m + dense)
    d0 = front[1] - front[0]
    heading = trajectory_headings(front[None], np.array([math.atan2(d0[1], d0[0])]),
                                  np.array([settings.body_length_m]))[0]
    pick = len(lead) + np.round((u - u[0]) / step).astype(int)
    front, heading = front[pick], heading[pick]
    axis = np.stack([np.cos(heading), np.sin(heading)], axis=-1)
    rear = front - axis * settings.body_length_m
    nrm = np.stack([-axis[:, 1], axis[:, 0]], axis=-1) * (settings.body_width_m / 2)
    return np.stack([front + nrm, front - nrm, rear - nrm, rear + nrm], axis=1)


class ZoneTable:
    """The movements of one map and the conflict zone of every pair (computed once per map)."""

    def __init__(self, index: MapIndex, settings: ZoneSettings) -> None:
        self.settings = settings
        self.movements = movements_of(index)
        self.by_lanes = {m.lanes: k for k, m in enumerate(self.movements)}
        self._by_internal: dict[str, list[int]] = {}
        for k, m in enumerate(self.movements):
            for lid in m.lanes[1:-1]:
                self._by_internal.setdefault(lid, []).append(k)
        n = len(self.movements)
        self.zone_in = np.full((n, n), np.inf)     # [i, j]: on movement i, w.r.t. movement j
        self.zone_out = np.full((n, n), -np.inf)
        s = settings
        grids = [np.arange(-s.approach_m, m.exit_u_m + 3 * s.body_length_m + 1e-9, s.spacing_m)
                 for m in self.movements]
        bodies = [_bodies(m, g, s) for m, g in zip(self.movements, grids, strict=True)]
        lo = [b.min(axis=(0, 1)) for b in bodies]
        hi = [b.max(axis=(0, 1)) for b in bodies]
        reach = s.gap_m + s.zone_margin_m
        for i in range(n):
            for j in range(i + 1, n):
                if self.movements[i].lanes[0] == self.movements[j].lanes[0]:
                    continue               # same incoming lane: ordered by car-following
                if (lo[i] > hi[j] + reach).any() or (lo[j] > hi[i] + reach).any():
                    continue
                bi, bj = bodies[i], bodies[j]
                # per-body boxes prune the pairs before the exact rectangle gap
                near = (((bi.min(axis=1)[:, None] <= bj.max(axis=1)[None] + reach)
                         & (bi.max(axis=1)[:, None] + reach >= bj.min(axis=1)[None])).all(axis=-1))
                ii, jj = np.nonzero(near)
                if ii.size == 0:
                    continue
                hit = rect_gap(bi[ii], bj[jj]) < reach
                if not hit.any():
                    continue
                ui, uj = grids[i][ii[hit]], grids[j][jj[hit]]
                out_i, out_j = ui.max() + s.spacing_m, uj.max() + s.spacing_m
                if self.movements[i].lanes[-1] == self.movements[j].lanes[-1]:
                    # a merge: once a body is wholly on the shared outgoing lane, the one behind
                    # follows it there (car-following), it need not wait for it to drive on
                    out_i = min(out_i, self.movements[i].exit_u_m + s.body_length_m + s.spacing_m)
                    out_j = min(out_j, self.movements[j].exit_u_m + s.body_length_m + s.spacing_m)
                self.zone_in[i, j], self.zone_out[i, j] = ui.min() - s.spacing_m, out_i
                self.zone_in[j, i], self.zone_out[j, i] = uj.min() - s.spacing_m, out_j
        first = self.zone_in.min(axis=1) if n else np.zeros(0)
        self.stop_u_m = first - s.hold_margin_m        # inf: a movement that crosses nothing
        # past this a vehicle has cleared every zone of its movement and its whole body left the junction
        exits = np.array([m.exit_u_m + s.body_length_m for m in self.movements])
        self.cruise_mps = np.array([_cruise_mps(index, m) for m in self.movements])
        self.clear_u_m = np.maximum(self.zone_out.max(axis=1), exits) if n else np.zeros(0)

    def movement_for(self, lanes: tuple[str, ...]) -> int | None:
        """The movement a vehicle's lane chain (from its current lane on) runs through, if any."""
        if len(lanes) < 2:
            return None
        if not lanes[0].startswith(":"):
            if not lanes[1].startswith(":"):
                return None
            k = 2
            while k < len(lanes) and lanes[k].startswith(":"):
                k += 1
            return self.by_lanes.get(tuple(lanes[:k + 1]))
        k = 0
        while k < len(lanes) and lanes[k].startswith(":"):
            k += 1
        suffix = tuple(lanes[:k + 1])
        for cand in self._by_internal.get(lanes[0], ()):
            mv = self.movements[cand].lanes
            if mv[len(mv) - len(suffix):] == suffix:
                return cand
        return None
