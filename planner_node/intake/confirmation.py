"""Path confirmation (Section IV-B.3 of the seed): which vehicles a query plans, and along what.

Static confirmation (per route, cached): the lane chain from the vehicle's lane through the junction
to the exit lane of its route's LAST edge; the destination is the end of that chain (the route's
last edge), clipped to the map bounds; the start is on the route's current edge.
Dynamic confirmation (every query, every vehicle): finite state, a lane the map knows, a position
inside the map bounds (plus a margin) and inside its lane polygon (distance to the lane centerline
at most half the lane width plus a tolerance), a route index that points into the route, and a
lane chain that reaches the route's last edge. A vehicle failing any check is EXCLUDED with a reason
(reported in the planner status) and, when its position is finite, becomes a fixed obstacle
(constant-velocity prediction) for the others; the others are planned as usual.

Vehicles more than ``release_after_m`` (25 m) into the LAST edge of their route are not planned:
they are released to SUMO, which drives them out of the network (a planned trajectory would have
to end at the map boundary, where the vehicle would never leave its route), and kept as
constant-velocity obstacles for the vehicles behind them (``released``; braking ones, closer to
the vehicle ahead than ``BRAKE_PREDICTION_HEADWAY_S`` wants, predicted braking to a stop). A
vehicle that SUMO's car-following would have to brake harder than ``release_max_brake_mps2``
right after the release (``planner_node.intake.handover``) is planned further instead (``held``), and
released anyway once ``release_by_m`` into the edge (``close_releases``, counted).

Output per planned vehicle: a ``VehicleTask`` with the reference path ahead (starting at its
position), the road's speed limit, the arc length to the junction entry and the lane chain.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from dsip_ros.config import STEP_LENGTH_S
from dsip_ros.types import IntersectionMap, LaneShape, StateSnapshot, VehicleState
from planner_node.intake import paths
from planner_node.intake.handover import RELEASE_MAX_BRAKE_MPS2, SUMO_MIN_GAP_M, ExitGap, handover_brake_mps2
from planner_node.numba_cache import f64

EXCLUDE_NON_FINITE = "non_finite_state"
EXCLUDE_UNKNOWN_LANE = "unknown_lane"
EXCLUDE_OFF_MAP = "off_map"
EXCLUDE_OFF_LANE = "off_lane"
EXCLUDE_BAD_ROUTE = "bad_route"
EXCLUDE_NO_PATH = "no_path_to_destination"
EXCLUDE_DUPLICATE = "duplicate_id"

# a released vehicle closer to the vehicle ahead than minGap + this x its speed is predicted braking
# to a stop (conservative: wider than SUMO's tau of released vehicles, planner_node.intake.handover)
BRAKE_PREDICTION_HEADWAY_S = 0.3

@dataclass(frozen=True)
class ConfirmationSettings:
    map_margin_m: float = 5.0
    lane_tolerance_m: float = 1.5
    path_spacing_m: float = 1.0
    path_reach_m: float = 120.0
    release_after_m: float = 25.0    # distance into the last edge after which SUMO drives a vehicle
    release_by_m: float = 60.0       # ... at the latest, even where SUMO would brake it hard (counted)
    release_max_brake_mps2: float = RELEASE_MAX_BRAKE_MPS2   # braking a release may hand SUMO

    def __post_init__(self) -> None:
        for name in ("path_spacing_m", "path_reach_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"ConfirmationSettings.{name} must be > 0, got {getattr(self, name)}")
        if self.map_margin_m < 0 or self.lane_tolerance_m < 0:
            raise ValueError("margins and tolerances must be >= 0")
        if not 0 <= self.release_after_m <= self.release_by_m:
            raise ValueError(f"ConfirmationSettings needs 0 <= release_after_m <= release_by_m, got "
                             f"{self.release_after_m} and {self.release_by_m}")
        if not self.release_max_brake_mps2 >= 0:
            raise ValueError(f"ConfirmationSettings.release_max_brake_mps2 must be >= 0, got "
                             f"{self.release_max_brake_mps2}")


@dataclass(frozen=True, eq=False)
class VehicleTask:
    state: VehicleState
    path_xy_m: np.ndarray        # (P, 2) from the current position onward, resampled
    speed_limit_mps: float
    along_m: float = 0.0         # arc length to the junction entry (lane order of followers)
    lanes: tuple[str, ...] = ()  # the lane chain from the current lane on (planner_node.windows.zones)


@dataclass(frozen=True)
class Exclusion:
    vehicle_id: str
    reason: str
    state: VehicleState | None = None


def _polyline(points) -> np.ndarray:
    arr = np.asarray(points, dtype=float).reshape(-1, 2)
    keep = np.concatenate([[True], np.hypot(*np.diff(arr, axis=0).T) > 1e-6]) if len(arr) > 1 else [True]
    return arr[keep]


def _cum(path: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])


def project(path: np.ndarray, xy: np.ndarray) -> tuple[float, float]:
    """(arc length of the closest point, distance to it) of one point onto a polyline of at
    least 2 points, over every segment (the first of equally near ones; compiled: a query makes
    about a thousand of these at 8-lane MaxD)."""
    if len(path) < 2:
        raise ValueError(f"a polyline to project onto needs at least 2 points, got {len(path)}")
    x, y = np.asarray(xy, dtype=float).reshape(2)
    return paths.project_polyline(f64(path), float(x), float(y))


def at_arc_length(path: np.ndarray, cum: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths s along the path; straight extrapolation past the end (compiled for a
    flat ``s``: ``paths.at_arc_length``, the same points)."""
    s = np.asarray(s, dtype=float)
    if s.ndim == 1 and len(path) >= 2:
        return paths.at_arc_length(f64(path), f64(cum), f64(s))
    idx = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(path) - 2)
    u = (s - cum[idx]) / np.maximum(cum[idx + 1] - cum[idx], 1e-12)
    return path[idx] + u[..., None] * (path[idx + 1] - path[idx])


@dataclass(frozen=True, eq=False)
class _Chain:
    path: np.ndarray
    cum: np.ndarray
    speed_limit_mps: float  # the road's limit: the highest of the chain's lanes (see confirm())
    entry_s: float = 0.0    # arc length where the chain enters the junction (first internal lane)
    lanes: tuple[str, ...] = ()


class MapIndex:
    """Lookups over one IntersectionMap, plus a cache of route lane chains and their paths."""

    def __init__(self, imap: IntersectionMap) -> None:
        self.imap = imap
        self.lanes: dict[str, LaneShape] = {ln.lane_id: ln for ln in imap.lanes}
        self.edges: dict[str, tuple[str, ...]] = dict(imap.edges)
        self.centerlines = {lid: _polyline(ln.centerline_xy_m) for lid, ln in self.lanes.items()}
        self._chains: dict[tuple[str, tuple[str, ...]], _Chain | None] = {}
        self.bounds = tuple(float(b) for b in imap.bounds_m)

    def lane_chain(self, lane_id: str, remaining_edges: tuple[str, ...]) -> tuple[str, ...] | None:
        """Lanes from lane_id through internal lanes along remaining_edges to the route's last edge."""
        chain = [lane_id]
        todo = list(remaining_edges)
        current = self.lanes[lane_id]
        for _ in range(64):
            if not todo and not current.lane_id.startswith(":"):
                return tuple(chain)
            nxt = None
            for cand_id in current.allowed_next_lanes:
                cand = self.lanes.get(cand_id)
                if cand is None:
                    continue
                if cand_id.startswith(":"):
                    # an internal lane: follow it only when it leads onto the next route edge
                    if self._internal_leads_to(cand, todo[0] if todo else None):
                        nxt = cand
                        break
                elif todo and cand.edge_id == todo[0]:
                    nxt = cand
                    break
            if nxt is None:
                return None
            if not nxt.lane_id.startswith(":"):
                todo.pop(0)
            chain.append(nxt.lane_id)
            current = nxt
        return None

    def _internal_leads_to(self, lane: LaneShape, edge: str | None, depth: int = 0) -> bool:
        if edge is None or depth > 8:
            return False
        for nid in lane.allowed_next_lanes:
            nxt = self.lanes.get(nid)
            if nxt is None:
                continue
            if nid.startswith(":"):
                if self._internal_leads_to(nxt, edge, depth + 1):
                    return True
            elif nxt.edge_id == edge:
                return True
        return False

    def chain_for(self, lane_id: str, route_edges: tuple[str, ...], route_index: int) -> _Chain | None:
        lane = self.lanes[lane_id]
        # on an internal lane SUMO's route index still points at the edge before the junction
        remaining = tuple(route_edges[route_index + 1:])
        key = (lane_id, remaining)
        if key in self._chains:
            return self._chains[key]
        candidates = [lane_id]
        if not lane_id.startswith(":"):
            # a vehicle on a lane that does not lead on (lane change pending): try its siblings, nearest first
            siblings = self.edges.get(lane.edge_id, ())
            others = [s for s in siblings if s != lane_id and s in self.lanes]
            candidates += sorted(others, key=lambda s: abs(self.lanes[s].index - lane.index))
        result = None
        for cand in candidates:
            if cand not in self.lanes:
                continue
            lanes = self.lane_chain(cand, remaining)
            if lanes is None:
                continue
            parts = [self.centerlines[lid] for lid in lanes]
            path = _polyline(np.concatenate(parts))
            if len(path) < 2:
                continue
            cum = _cum(path)
            entry_s = None
            lengths = np.cumsum([_cum(p)[-1] for p in parts])
            for k, lid in enumerate(lanes):
                if lid.startswith(":") and entry_s is None:
                    entry_s = float(lengths[k - 1]) if k > 0 else 0.0
            limit = max((self.lanes[lid].speed_limit_mps for lid in lanes), default=0.0)
            result = _Chain(path=path, cum=cum, speed_limit_mps=float(limit),
                            entry_s=entry_s if entry_s is not None else 0.0, lanes=tuple(lanes))
            break
        self._chains[key] = result
        return result


@dataclass(frozen=True)
class Confirmation:
    tasks: list[VehicleTask]
    excluded: list[Exclusion]
    released: list[VehicleState]
    released_braking: frozenset[str] = frozenset()  # of the released: predicted braking to a stop
    held: tuple[str, ...] = ()            # past release_after_m, planned on: SUMO would brake them hard
    close_releases: tuple[str, ...] = ()  # released at release_by_m although SUMO will brake them hard


def exit_gaps(vehicles: tuple[VehicleState, ...], index: MapIndex) -> dict[str, ExitGap]:
    """Every vehicle on the last edge of its route, off the junction: how far into its lane it is,
    the gap to the vehicle ahead on that lane and that vehicle's speed (first of duplicate ids)."""
    exiting: set[str] = set()
    lanes: set[str] = set()
    for v in vehicles:
        lane = index.lanes.get(v.lane_id)
        if (lane is None or v.lane_id.startswith(":") or not v.route_edges
                or lane.edge_id != v.route_edges[-1]):
            continue
        exiting.add(v.id)
        lanes.add(v.lane_id)
    by_lane: dict[str, list[tuple[float, VehicleState]]] = {}
    seen: set[str] = set()
    for v in vehicles:
        if v.lane_id not in lanes or v.id in seen or not (math.isfinite(v.x_m) and math.isfinite(v.y_m)):
            continue
        seen.add(v.id)
        center = index.centerlines[v.lane_id]
        if len(center) >= 2:
            by_lane.setdefault(v.lane_id, []).append((project(center, np.array([v.x_m, v.y_m]))[0], v))
    out: dict[str, ExitGap] = {}
    for rows in by_lane.values():
        rows.sort(key=lambda r: r[0])
        for k, (s, v) in enumerate(rows):
            if v.id not in exiting:
                continue
            if k + 1 < len(rows):
                s_front, front = rows[k + 1]
                speed = front.speed_mps if math.isfinite(front.speed_mps) else 0.0
                out[v.id] = ExitGap(s, s_front - front.length_m - s, max(speed, 0.0))
            else:
                out[v.id] = ExitGap(s, math.inf, math.inf)
    return out


def lane_leaders(tasks: list[VehicleTask]) -> np.ndarray:
    """(n,) index of the vehicle ahead of each vehicle on its lane (the next one closer to, or
    further past, the junction entry), -1 for the first on a lane. The bookings, the walk's order
    and its ``leader_stop_check`` use it."""
    out = np.full(len(tasks), -1, dtype=int)
    by_lane: dict[str, list[int]] = {}
    for b, task in enumerate(tasks):
        by_lane.setdefault(task.state.lane_id, []).append(b)
    for rows in by_lane.values():
        rows.sort(key=lambda b: tasks[b].along_m)
        for ahead, b in itertools.pairwise(rows):
            out[b] = ahead
    return out


def confirm(snapshot: StateSnapshot, index: MapIndex, settings: ConfirmationSettings,
            released_before: frozenset[str] = frozenset(),
            planned_from: Mapping[str, VehicleState] | None = None) -> Confirmation:
    """See the module docstring. ``released_before``: ids released by an earlier query, which stay
    released (SUMO keeps them; a release is never taken back). ``planned_from``: the state each
    vehicle is planned from, by id, when it is not the measured one (``planner_node.intake.lead``:
    where it will be when the plan takes effect); the checks are made on the measured states."""
    tasks: list[VehicleTask] = []
    excluded: list[Exclusion] = []
    released: list[VehicleState] = []
    braking: set[str] = set()
    held: list[str] = []
    close: list[str] = []
    gaps = exit_gaps(snapshot.vehicles, index)
    # the braking SUMO would need is per step: a states message without a usable step length (a
    # bad message) is read with SUMO's 0.1 s, so that it cannot stop planning for everybody
    step_s = (snapshot.step_length_s if math.isfinite(snapshot.step_length_s) and snapshot.step_length_s > 0
              else STEP_LENGTH_S)
    seen: set[str] = set()
    offsets = np.arange(0.0, settings.path_reach_m + 1e-9, settings.path_spacing_m)
    min_x, min_y, max_x, max_y = index.bounds
    m = settings.map_margin_m
    for st in snapshot.vehicles:
        if st.id in seen:
            excluded.append(Exclusion(st.id, EXCLUDE_DUPLICATE, None))
            continue
        seen.add(st.id)
        if not st.is_finite():
            excluded.append(Exclusion(st.id, EXCLUDE_NON_FINITE, st))
            continue
        if not (min_x - m <= st.x_m <= max_x + m and min_y - m <= st.y_m <= max_y + m):
            excluded.append(Exclusion(st.id, EXCLUDE_OFF_MAP, st))
            continue
        lane = index.lanes.get(st.lane_id)
        if lane is None:
            excluded.append(Exclusion(st.id, EXCLUDE_UNKNOWN_LANE, st))
            continue
        xy = np.array([st.x_m, st.y_m])
        center = index.centerlines[st.lane_id]
        if len(center) >= 2:
            _, lat = project(center, xy)
            if lat > lane.width_m / 2 + settings.lane_tolerance_m:
                excluded.append(Exclusion(st.id, EXCLUDE_OFF_LANE, st))
                continue
        if not st.route_edges or not 0 <= st.route_index < len(st.route_edges):
            excluded.append(Exclusion(st.id, EXCLUDE_BAD_ROUTE, st))
            continue
        # released only once straight on its exit lane (the constant-velocity prediction holds)
        on_last = (not st.lane_id.startswith(":") and lane.edge_id == st.route_edges[-1]
                   and len(st.route_edges) > 1)
        gap = gaps.get(st.id) if on_last else None
        if on_last and (gap is None or gap.into_lane_m >= settings.release_after_m):
            brake = (0.0 if gap is None or st.id in released_before
                     else handover_brake_mps2(gap, st.speed_mps, step_s))
            hard = brake > settings.release_max_brake_mps2
            if not hard or gap.into_lane_m >= settings.release_by_m:
                released.append(st)
                if hard:
                    close.append(st.id)
                if gap is not None and gap.gap_m < (SUMO_MIN_GAP_M + BRAKE_PREDICTION_HEADWAY_S
                                                    * max(st.speed_mps, 0.0)):
                    braking.add(st.id)
                continue
            held.append(st.id)
        chain = index.chain_for(st.lane_id, tuple(st.route_edges), st.route_index)
        if chain is None:
            excluded.append(Exclusion(st.id, EXCLUDE_NO_PATH, st))
            continue
        if planned_from is not None:
            st = planned_from.get(st.id, st)
        # the road's limit along the whole chain: SUMO gives junction-internal turn lanes lower
        # "speeds" (curvature comfort, e.g. 6.6 m/s); a vehicle entering one must not be told to
        # drop to it within a step
        v_lim = chain.speed_limit_mps if chain.speed_limit_mps > 0 else 13.89
        # the reference path from the vehicle on: one compiled call (``project`` and
        # ``at_arc_length`` of the chain)
        s0, ahead = paths.chain_task_points(chain.path, chain.cum, st.x_m, st.y_m, offsets)
        tasks.append(VehicleTask(state=st, path_xy_m=ahead, speed_limit_mps=v_lim,
                                 along_m=float(chain.entry_s - s0), lanes=chain.lanes))
    return Confirmation(tasks=tasks, excluded=excluded, released=released,
                        released_braking=frozenset(braking), held=tuple(held), close_releases=tuple(close))
