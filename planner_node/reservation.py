"""Conflict-zone reservations at the junction: first come, first served, kept across queries.

Why: the fallback walk keeps every query conflict-free, but on its own it lets vehicles enter the
junction and stop wherever their path is blocked; from about 40 s of 4-lane MedD on, vehicles of
all four legs then stood inside the junction, each in another's way (gridlock; session 2). This
module is about liveness only, never safety: whatever it decides, the walk still checks every
trajectory against everything committed before it (exact footprints, every step).

The rule (AIM-style, at the level of conflict zones instead of tiles):

- A **movement** is one way through the junction: incoming lane, the junction-internal lane(s),
  outgoing lane (``Movement``). For every pair of movements that do not share their incoming lane
  (those are ordered by car-following), ``ZoneTable`` finds the **conflict zone**: on each
  movement, the first and last front-bumper position (arc length from the junction entry, ``u``)
  at which a nominal body on it comes within the footprint gap of a body anywhere on the other
  movement. A body whose front is before ``in`` or past ``out`` is never in the other's way.
- A vehicle is **admitted** once it could no longer stop comfortably (``admit_decel_mps2``) before
  its **stop line** after driving on for ``admit_lead_s`` (the stop line lies ``hold_margin_m``
  before the first zone of its movement with any other movement: standing there it is in nobody's
  way), once it waits within ``admit_margin_m`` of it, or once it is past it; admissions are in
  order of arrival, a vehicle never before the vehicle ahead of it on its lane. The order of
  admission is kept across queries (``Reservations``).
- A vehicle not admitted holds at its stop line. An admitted vehicle B holds before the zone it
  shares with any vehicle A admitted before it until A has **cleared** that zone (A's front past
  its ``out``), unless B can no longer stop before it within ``hold_decel_mps2``.
- The walk commits admitted vehicles first, in admission order.
- With ``enter_clear`` (off by default; ``enter_clear:=true``) an admitted vehicle that has not
  passed its stop line holds there, not at its first uncleared zone, until every zone an earlier
  vehicle shares with it is clear: it enters the junction only when it can drive through. Without
  it, admitted vehicles drove into the junction up to the next uncleared zone and stood there
  inside the zones of later vehicles of other movements, which then waited too although their
  way was free (a 4-lane MedD trace, session 4). It only moves waits back to the stop line, which
  lies outside every zone, so the argument below holds as it is.
- With ``phases`` (on by default, ``planner_node.phases``) an arriving vehicle is admitted only
  while its movement is in the active phase (or when it can no longer stop before its first zone
  at ``hold_decel_mps2``), and when a phase ends the admissions of the vehicles that can still stop
  comfortably at their stop line are withdrawn: both only make vehicles wait at their stop lines,
  outside every zone, so the argument below holds as it is.

Why this cannot gridlock: a vehicle only ever waits for vehicles admitted before it (or for the
vehicle ahead on its lane, admitted before it too), and where it waits its body is outside the
zones of every earlier vehicle it has not let pass, so it is never in their way. The earliest
admitted vehicle waits for nobody; by induction every admitted vehicle gets through. (Geometry is
sampled every ``spacing_m`` and widened by one sample on each side; bodies are the nominal
``body_length_m`` x ``body_width_m``.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner_node.confirmation import MapIndex, VehicleTask, at_arc_length, lane_leaders, project
from planner_node.conflicts import rect_gap, trajectory_headings
from planner_node.fallback import HOLD_TOLERANCE_M
from planner_node.phases import PhaseScheduler

TRACTRIX_STEP_M = 0.5        # front positions the zone bodies' headings are integrated over


@dataclass(frozen=True)
class ReservationSettings:
    gap_m: float = 1.6              # footprint gap the zones keep (clearance + safety margin)
    zone_margin_m: float = 0.0      # on top of the gap (adjacent parallel lanes are 1.7 m apart)
    body_length_m: float = 5.0
    body_width_m: float = 1.8
    spacing_m: float = 0.5          # positions sampled along each movement (zones widened by one)
    approach_m: float = 20.0        # zones are searched from this far before the junction entry
    admit_decel_mps2: float = 3.0   # admitted once it could no longer stop comfortably ...
    admit_lead_s: float = 2.0       # ... within this much time from now
    admit_margin_m: float = 5.0     # a vehicle waiting this close to its line counts as arrived
    hold_margin_m: float = 0.5      # a hold line lies this far before the zone
    platoon_max: int = 8            # an admitted vehicle takes up to this many of its lane with it ...
    platoon_gap_m: float = 12.0     # ... each within this of the one ahead (front to front)
    gap_s: float = 1.0              # gap acceptance: margin between B clearing and A arriving
    clear_accel_mps2: float = 1.5   # gap acceptance: B's estimate (the prior's gentle acceleration)
    reach_accel_mps2: float = 2.6   # gap acceptance: A's estimate (SUMO's acceleration: the earliest)
    hold_decel_mps2: float = 6.0    # a hold it cannot make at this deceleration is dropped (the follow floor)
    enter_clear: bool = False       # an admitted vehicle enters only once every zone ahead of it is clear

    def __post_init__(self) -> None:
        for name in ("gap_m", "body_length_m", "body_width_m", "spacing_m", "approach_m",
                     "admit_decel_mps2", "hold_decel_mps2", "clear_accel_mps2", "reach_accel_mps2"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"ReservationSettings.{name} must be positive and finite, got {v}")
        if self.platoon_max < 1:
            raise ValueError(f"ReservationSettings.platoon_max must be >= 1, got {self.platoon_max}")
        for name in ("zone_margin_m", "admit_margin_m", "hold_margin_m", "admit_lead_s", "gap_s",
                     "platoon_gap_m"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"ReservationSettings.{name} must be >= 0 and finite, got {v}")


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


def _bodies(m: Movement, u: np.ndarray, settings: ReservationSettings) -> np.ndarray:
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

    def __init__(self, index: MapIndex, settings: ReservationSettings) -> None:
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

    def crosses_nothing(self, movement: np.ndarray) -> np.ndarray:
        """(n,) bool: each vehicle's movement (``ReservationView.movement``; -1: none) crosses no
        other: it has no conflict zone and its stop line is at infinity, so no reservation ever
        holds or admits a vehicle on it (a right turn on its own lane)."""
        movement = np.asarray(movement, dtype=int)
        out = np.zeros(movement.shape, dtype=bool)
        on = movement >= 0
        out[on] = ~np.isfinite(self.stop_u_m[movement[on]])
        return out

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


@dataclass(frozen=True, eq=False)
class ReservationView:
    """What one query's vehicles get: admission rank (-1: none), hold line, movement (-1: none)."""

    rank: np.ndarray           # (n,) int, order of admission
    hold_m: np.ndarray         # (n,) arc length from the vehicle's front to its hold line, inf = none;
                               # negative (down to -HOLD_TOLERANCE_M): the vehicle is past its line
    movement: np.ndarray       # (n,) int
    admitted_now: int          # admissions made by this query
    forced_now: int = 0        # of them, outside the active phase because they could not stop
    revoked_now: int = 0       # admissions withdrawn by this query (their phase ended)
    phase: int = -1            # the active phase (planner_node.phases), -1: none or no batching
    preempted_now: int = 0     # 1: this query's phase switch was a starving movement's preemption

    @property
    def admitted(self) -> int:
        return int(np.count_nonzero(self.rank >= 0))

    @property
    def holding(self) -> int:
        return int(np.count_nonzero(np.isfinite(self.hold_m)))


class Reservations:
    """The admission order across queries. ``update(tasks, now_s)`` once per query, in query order.

    With ``phases`` (``planner_node.phases``) an arriving vehicle is admitted only while its
    movement is in the active phase, or when it can no longer stop comfortably before its stop
    line (``forced``)."""

    def __init__(self, table: ZoneTable, phases: PhaseScheduler | None = None) -> None:
        if phases is not None and phases.n_movements != len(table.movements):
            raise ValueError(f"the phase scheduler has {phases.n_movements} movements, "
                             f"the zone table {len(table.movements)}")
        self.table = table
        self.phases = phases
        self.forced = 0                      # admissions outside the active phase (could not stop)
        self.revoked = 0                     # admissions withdrawn when their phase ended
        self._admitted: dict[str, tuple[int, int]] = {}     # id -> (rank, movement)
        self._next_rank = 0
        self._passed: dict[str, int] = {}    # id -> how often a platoon was moved ahead of it
        self._waiting_since: dict[str, float] = {}   # id -> first query it was phase demand

    def update(self, tasks: list[VehicleTask], now_s: float | None = None) -> ReservationView:
        table, s = self.table, self.table.settings
        if self.phases is not None and (now_s is None or not math.isfinite(now_s)):
            raise ValueError(f"Reservations with phases need the query's time now_s, got {now_s!r}")
        n = len(tasks)
        movement = np.full(n, -1)
        u = np.full(n, np.nan)
        for b, task in enumerate(tasks):
            k = table.movement_for(task.lanes)
            held = self._admitted.get(task.state.id)
            if k is None and held is not None:
                k = held[1]                     # past the junction: still tracked on its movement
            if k is None:
                continue
            movement[b] = k
            u[b] = table.movements[k].progress_m(np.array([task.state.x_m, task.state.y_m]))
        # forget vehicles that left (absent, or wholly past the junction)
        present = {task.state.id: b for b, task in enumerate(tasks)}
        for b in range(n):
            if movement[b] >= 0 and u[b] > table.clear_u_m[movement[b]]:
                movement[b] = -1                 # wholly past the junction: no longer takes part
        for vid in list(self._admitted):
            b = present.get(vid)
            if b is None or movement[b] < 0:
                del self._admitted[vid]
                self._passed.pop(vid, None)
        for vid, b in present.items():
            held = self._admitted.get(vid)
            if held is not None and held[1] != movement[b]:
                self._admitted[vid] = (held[0], int(movement[b]))   # chain changed (lane change)
        leader = lane_leaders(tasks)
        allowed = None
        revoked_now = 0
        preempted_now = 0
        if self.phases is not None:
            preemptions = self.phases.preemptions
            allowed = self._phase_demand(tasks, movement, u, now_s)
            preempted_now = self.phases.preemptions - preemptions
            revoked_now = self._revoke(tasks, movement, u, leader, allowed)
            self.revoked += revoked_now
        admitted_now, forced_now = self._admit(tasks, movement, u, leader, allowed)
        self.forced += forced_now
        self._let_through(tasks, movement, u, leader)
        rank = np.full(n, -1)
        for vid, b in present.items():
            if vid in self._admitted:
                rank[b] = self._admitted[vid][0]
        hold = np.full(n, np.inf)
        speed = np.array([max(task.state.speed_mps, 0.0) for task in tasks])
        by_rank = sorted(np.nonzero(rank >= 0)[0], key=lambda b: rank[b])
        for b in range(n):
            if movement[b] >= 0 and rank[b] < 0:
                hold[b] = table.stop_u_m[movement[b]] - u[b]
        for pos, b in enumerate(by_rank):
            mb = movement[b]
            line = np.inf
            for a in by_rank[:pos]:
                ma = movement[a]
                if u[a] > table.zone_out[ma, mb]:
                    continue                     # A has cleared the zone (or there is none)
                line = min(line, table.zone_in[mb, ma] - s.hold_margin_m - u[b])
            if s.enter_clear and np.isfinite(line) and u[b] < table.stop_u_m[mb]:
                line = min(line, table.stop_u_m[mb] - u[b])   # not into the junction before it is clear
            hold[b] = line
        stop = speed * speed / (2 * s.hold_decel_mps2)
        feasible = stop <= hold + s.hold_margin_m
        # a vehicle past its line holds where it stands: the hold lies up to the walk's tolerance
        # behind it, so no sample may end ahead of it. Clipped at 0 (until session 28), the line,
        # measured anew from the front every query, let a waiting vehicle creep on by the tolerance
        # each query, into its first zone and then a gridlock (docs/planner.md, "Junction reservations")
        hold = np.where(feasible, np.maximum(hold, -HOLD_TOLERANCE_M), np.inf)
        phase = -1 if self.phases is None or self.phases.active is None else self.phases.active
        return ReservationView(rank=rank, hold_m=hold, movement=movement, admitted_now=admitted_now,
                               forced_now=forced_now, revoked_now=revoked_now, phase=phase,
                               preempted_now=preempted_now)

    def _before_zones(self, k: int, u_m: float) -> bool:
        """Whether a front at ``u_m`` on movement ``k`` is before every zone (at most at its stop line
        plus ``hold_margin_m``, where the first zone begins): there it is in nobody's way."""
        return bool(u_m < self.table.stop_u_m[k] + self.table.settings.hold_margin_m)

    def _can_stop(self, task: VehicleTask, k: int, u_m: float, decel_mps2: float) -> bool:
        """Whether the vehicle can still stop at its stop line braking at ``decel_mps2``."""
        v = max(task.state.speed_mps, 0.0)
        return bool(self.table.stop_u_m[k] - u_m >= v * v / (2 * decel_mps2))

    def _revoke(self, tasks: list[VehicleTask], movement: np.ndarray, u: np.ndarray, leader: np.ndarray,
                allowed: np.ndarray) -> int:
        """Withdraw the admission of every vehicle whose movement is not in the active phase and
        that can still stop comfortably at its stop line, and of the vehicles behind it on its lane.

        Without this the vehicles admitted under the previous phase, standing at their stop lines
        and holding for earlier ones, stayed before the new phase's vehicles in the order, which
        then held for them (a 4-lane MedD trace, session 5). A withdrawn vehicle is one not
        admitted: it holds at its stop line, outside every zone, and is admitted again (with a new
        rank) when its phase comes; so the argument against gridlock is unchanged."""
        follower = _lane_followers(leader)
        drop = set()
        for b, task in enumerate(tasks):
            k = movement[b]
            if (k < 0 or allowed[k] or task.state.id not in self._admitted
                    or not self._before_zones(k, u[b])
                    or not self._can_stop(task, k, u[b], self.table.settings.admit_decel_mps2)):
                continue
            f = b
            while f >= 0 and f not in drop:
                if tasks[f].state.id in self._admitted:
                    drop.add(f)
                f = follower[f]
        for b in drop:
            del self._admitted[tasks[b].state.id]
            self._passed.pop(tasks[b].state.id, None)
        return len(drop)

    def _phase_demand(self, tasks: list[VehicleTask], movement: np.ndarray, u: np.ndarray,
                      now_s: float) -> np.ndarray:
        """Each movement's demand and longest wait, handed to the scheduler; returns the allowed
        movements. Demand: the vehicles within ``demand_range_m`` of their stop line and before
        their zones, admitted or not (an admitted vehicle that has not entered still needs its
        phase: counting only the others ended a phase as soon as its platoons were admitted, and
        withdrew their admissions, in session 5's first try). Wait: since a vehicle not admitted
        became demand. Crossing: a vehicle of the movement is past its stop line (by more than
        ``hold_margin_m``) and not yet wholly past the junction."""
        table, scheduler = self.table, self.phases
        n_mov = len(table.movements)
        demand = np.zeros(n_mov)
        wait = np.zeros(n_mov)
        crossing = np.zeros(n_mov, dtype=bool)
        since: dict[str, float] = {}
        for b, task in enumerate(tasks):
            k = movement[b]
            if k < 0:
                continue
            to_line = table.stop_u_m[k] - u[b]
            if to_line <= -table.settings.hold_margin_m:
                crossing[k] = True
                continue
            if to_line > scheduler.settings.demand_range_m:
                continue
            demand[k] += 1
            vid = task.state.id
            if vid in self._admitted:
                continue
            since[vid] = self._waiting_since.get(vid, now_s)
            wait[k] = max(wait[k], now_s - since[vid])
        self._waiting_since = since
        return scheduler.update(now_s, demand, wait, crossing)

    def _let_through(self, tasks: list[VehicleTask], movement: np.ndarray, u: np.ndarray,
                     leader: np.ndarray) -> int:
        """Gap acceptance: move an admitted vehicle B ahead of the earlier vehicles it would wait for
        when B clears the shared zones (accelerating gently) ``gap_s`` before any of them could
        reach them (accelerating hard), and every one of them can still stop before its zone with
        B (``hold_decel_mps2``): from then on they hold for B. The order stays a total order, so
        the argument against gridlock is unchanged; a B slower than estimated costs time, never
        safety (the walk checks every trajectory). Never ahead of the vehicle ahead on its lane."""
        table, s = self.table, self.table.settings
        present = {task.state.id: b for b, task in enumerate(tasks)}
        order = sorted((b for vid, b in present.items() if vid in self._admitted),
                       key=lambda b: self._admitted[tasks[b].state.id][0])
        if len(order) < 2:
            return 0
        speed = [max(task.state.speed_mps, 0.0) for task in tasks]
        moved = 0
        for pos in range(1, len(order)):
            b = order[pos]
            mb = movement[b]
            vb = speed[b]
            blockers = [q for q, a in enumerate(order[:pos]) if np.isfinite(table.zone_in[mb, movement[a]])
                        and u[a] <= table.zone_out[movement[a], mb]]
            if not blockers:
                continue
            lead = leader[b]
            if self._platoon_jump(tasks, order, pos, blockers, lead, movement, u, speed):
                moved += 1
                continue
            first = blockers[0]
            if lead >= 0 and lead in order[first:pos]:
                continue                       # never ahead of its own leader
            ok = True
            for q in blockers:
                a = order[q]
                ma = movement[a]
                to_zone = table.zone_in[ma, mb] - s.hold_margin_m - u[a]
                if speed[a] ** 2 / (2 * s.hold_decel_mps2) > to_zone:
                    ok = False                 # it could no longer hold for B
                    break
                t_a = _travel_time_s(to_zone, speed[a], s.reach_accel_mps2, table.cruise_mps[ma])
                t_b = _travel_time_s(table.zone_out[mb, ma] - u[b], vb, s.clear_accel_mps2,
                                     table.cruise_mps[mb])
                if t_b + s.gap_s > t_a:
                    ok = False
                    break
            if not ok:
                continue
            order.insert(first, order.pop(pos))
            moved += 1
        if moved:
            ranks = sorted(self._admitted[tasks[b].state.id][0] for b in order)
            for r, b in zip(ranks, order, strict=True):
                vid = tasks[b].state.id
                self._admitted[vid] = (r, self._admitted[vid][1])
        return moved

    def _platoon_jump(self, tasks: list[VehicleTask], order: list[int], pos: int, blockers: list[int],
                      lead: int, movement: np.ndarray, u: np.ndarray, speed: list[float]) -> bool:
        """Platoons: B, close behind its lane leader, moves up to right behind it, ahead of the
        vehicles admitted between them that it would wait for, when each of those can still hold
        for B and has been passed this way fewer than ``platoon_max`` times (then the order is
        first come first served again for it). Strict alternation of single vehicles from crossing
        streams, each starting from rest once the other has cleared, is what made the reservations
        slow; a platoon crosses at car-following headways (session 3)."""
        table, s = self.table, self.table.settings
        if lead < 0 or lead not in order[:pos] or u[lead] - u[order[pos]] > s.platoon_gap_m:
            return False
        p_lead = order.index(lead)
        passed = [order[q] for q in blockers if q > p_lead]
        if not passed:
            return False
        b = order[pos]
        mb = movement[b]
        for a in passed:
            ma = movement[a]
            to_zone = table.zone_in[ma, mb] - s.hold_margin_m - u[a]
            if (speed[a] ** 2 / (2 * s.hold_decel_mps2) > to_zone
                    or self._passed.get(tasks[a].state.id, 0) >= s.platoon_max):
                return False
        for a in passed:
            self._passed[tasks[a].state.id] = self._passed.get(tasks[a].state.id, 0) + 1
        order.insert(p_lead + 1, order.pop(pos))
        return True

    def _admit(self, tasks: list[VehicleTask], movement: np.ndarray, u: np.ndarray,
               leader: np.ndarray, allowed: np.ndarray | None) -> tuple[int, int]:
        """Admissions of this query and, of them, those outside the active phase (``allowed``:
        the movements of the active phase, None without batching)."""
        table, s = self.table, self.table.settings
        waiting = [b for b in range(len(tasks))
                   if movement[b] >= 0 and tasks[b].state.id not in self._admitted]
        if not waiting:
            return 0, 0

        def to_line(b: int) -> float:
            v = max(tasks[b].state.speed_mps, 0.0)
            return float(table.stop_u_m[movement[b]] - u[b] - v * v / (2 * s.admit_decel_mps2)
                         - v * s.admit_lead_s)

        # past the stop line already (a restart, or it could not stop): admitted at once, the
        # furthest in first; then the arrivals, first come first served
        inside = sorted((b for b in waiting if u[b] >= table.stop_u_m[movement[b]]), key=lambda b: -u[b])
        inside_set = set(inside)
        arrived = sorted((b for b in waiting if b not in inside_set and to_line(b) <= s.admit_margin_m),
                         key=to_line)
        follower = _lane_followers(leader)
        count = forced = 0
        for b in inside + arrived:
            if tasks[b].state.id in self._admitted:
                continue                         # came in with the platoon of the vehicle ahead
            lead = leader[b]
            if (b not in inside_set and lead >= 0 and movement[lead] >= 0
                    and tasks[lead].state.id not in self._admitted):
                continue                         # never before the vehicle ahead on its lane
            if allowed is not None and not allowed[movement[b]] and self._before_zones(movement[b], u[b]):
                if self._can_stop(tasks[b], movement[b], u[b] - s.hold_margin_m, s.hold_decel_mps2):
                    continue                     # not its phase: it holds at its stop line
                forced += 1
            self._admitted[tasks[b].state.id] = (self._next_rank, int(movement[b]))
            self._next_rank += 1
            count += 1
            # its platoon: the vehicles queued right behind it on its lane go with it
            f, size = follower[b], 1
            while (f >= 0 and size < s.platoon_max and movement[f] >= 0
                   and (allowed is None or allowed[movement[f]])
                   and tasks[f].state.id not in self._admitted and u[leader[f]] - u[f] <= s.platoon_gap_m):
                self._admitted[tasks[f].state.id] = (self._next_rank, int(movement[f]))
                self._next_rank += 1
                count += 1
                size += 1
                f = follower[f]
        return count, forced


def _travel_time_s(d_m: float, v_mps: float, a_mps2: float, cap_mps: float) -> float:
    """Time to travel ``d_m`` from ``v_mps`` accelerating at ``a_mps2`` up to ``cap_mps``."""
    if d_m <= 0:
        return 0.0
    v = max(v_mps, 0.0)
    cap = max(cap_mps, v, 0.1)
    t1 = (cap - v) / a_mps2
    d1 = (v + cap) / 2 * t1
    if d_m <= d1:
        return (-v + math.sqrt(v * v + 2 * a_mps2 * d_m)) / a_mps2
    return t1 + (d_m - d1) / cap


def _lane_followers(leader: np.ndarray) -> np.ndarray:
    """Index of the nearest vehicle behind on the same lane (-1: none), from ``lane_leaders``."""
    follower = np.full(len(leader), -1)
    for b, lead in enumerate(leader):
        if lead >= 0:
            follower[lead] = b
    return follower
