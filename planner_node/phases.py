"""Movement batching for the reservations: admit compatible movements together, like phases.

Why: first come, first served alternates conflicting movements vehicle by vehicle, and every
alternation costs a start from rest behind a vehicle that has to clear a long zone first. The
fixed-time signal serves compatible movements (opposite straights, opposite left turns, the right
turns) together for 20-40 s, and at every density of the 15 settings it passed more vehicles than
the first-come-first-served reservations (session 4). Batching keeps the junction signal-free
(no signal heads, no amber, no all-red: an admitted vehicle still holds only for the zones of the
vehicles admitted before it and crosses as soon as they are clear), but decides WHO is admitted
next by movement groups instead of by arrival alone.

- A **phase** is a maximal set of movements no two of which share a conflict zone
  (``maximal_phases`` over ``compatibility``, Bron-Kerbosch with pivoting; 4-lane: 8 phases, among
  them the signal's four: each pair of opposite straights or opposite left turns with the right
  turns that cross neither).
- ``PhaseScheduler.update`` keeps one phase **active**. Every query it is given, per movement, the
  demand (the vehicles within ``demand_range_m`` of their stop line that have not entered their
  first zone, admitted or not) and how long the longest-waiting vehicle not admitted has waited.
  The active phase stays at least ``min_green_s``; it ends when
  none of its movements has demand and another has (gap-out), or after ``max_green_s`` when
  another movement has demand (max-out). The next phase is the one with the most demand among
  the phases that serve a movement with demand outside the active one, except that a vehicle
  waiting ``max_wait_s`` or longer gets a phase with its movement next (no starvation), at the
  active phase's own end (gap-out or max-out): the starving movement decides which phase comes
  next. With ``starving_preempts`` (the default until session 29) it ends the active phase at
  once, after ``min_green_s``; at saturation that cut most phases short.
- An option, off by default (session 33): ``green_from_crossing`` starts the maximum green of
  a phase only once every movement it newly serves (with demand at the switch) has a vehicle past
  its stop line, at most ``max_clearance_s`` after the switch: a movement whose first vehicle
  holds for the last vehicles of the phase before loses that time from its green otherwise (at
  6 lanes, in a closed loop without CBS, a left turn started 7.4 s into its 20 s green and passed
  a third fewer vehicles than the other left turns; docs/planner.md, session 33). It adds at
  most ``max_clearance_s`` to every movement's wait bound.
- The reservations then admit an arriving vehicle only when its movement is in the active phase,
  unless it can no longer stop before its first zone at the holds' deceleration (it is admitted
  anyway: counted in ``Reservations.forced``); when a phase ends they withdraw the admissions of
  the vehicles that can still stop comfortably at their stop line. Gating only delays admissions
  and a vehicle not admitted holds at its stop line, outside every zone, so the argument of
  ``planner_node.reservation`` against gridlock holds unchanged, and with a bounded green every
  movement with demand is served.

Pure core: no ROS, no SUMO; ``compatibility`` needs only the zone table's matrices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class PhaseSettings:
    min_green_s: float = 4.0       # a phase is kept at least this long
    max_green_s: float = 20.0      # then ended when another movement has demand
    demand_range_m: float = 60.0   # vehicles this close to their stop line (not yet in a zone) are demand
    max_wait_s: float = 60.0       # a vehicle waiting this long gets a phase with its movement next
    # False (the default since session 29): a starving movement is served at the active phase's
    # own end (gap-out or max-out), so it waits at most max_wait_s + max_green_s; True (until
    # session 29): it ends the active phase at once (after min_green_s)
    starving_preempts: bool = False
    # True: the maximum green counts from when every movement the phase newly serves (with demand at
    # the switch) has a vehicle past its stop line, or from max_clearance_s after the switch, if
    # sooner; False (the default): from the switch (session 33)
    green_from_crossing: bool = False
    max_clearance_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("min_green_s", "max_green_s", "demand_range_m", "max_wait_s", "max_clearance_s"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"PhaseSettings.{name} must be positive and finite, got {v}")
        if self.min_green_s > self.max_green_s:
            raise ValueError(f"PhaseSettings.min_green_s ({self.min_green_s}) must not exceed "
                             f"max_green_s ({self.max_green_s})")


def compatibility(zone_in: np.ndarray) -> np.ndarray:
    """(n, n) bool: movements i and j may be admitted together (no conflict zone either way).

    ``zone_in[i, j]`` is finite where movement i has a zone with movement j (``ZoneTable``); pairs
    that share their incoming lane have none (car-following orders them) and are compatible."""
    zone_in = np.asarray(zone_in, dtype=float)
    if zone_in.ndim != 2 or zone_in.shape[0] != zone_in.shape[1]:
        raise ValueError(f"zone_in must be a square matrix, got shape {zone_in.shape}")
    conflict = np.isfinite(zone_in)
    return ~(conflict | conflict.T)


def maximal_phases(compat: np.ndarray) -> tuple[frozenset[int], ...]:
    """Every maximal set of pairwise compatible movements (Bron-Kerbosch with pivoting), sorted."""
    compat = np.asarray(compat, dtype=bool)
    n = compat.shape[0]
    neighbours = [frozenset(j for j in range(n) if j != i and compat[i, j] and compat[j, i])
                  for i in range(n)]
    found: list[frozenset[int]] = []

    def expand(chosen: frozenset[int], candidates: set[int], excluded: set[int]) -> None:
        if not candidates and not excluded:
            found.append(chosen)
            return
        pivot = max(candidates | excluded, key=lambda v: len(candidates & neighbours[v]))
        for v in sorted(candidates - neighbours[pivot]):
            expand(chosen | {v}, candidates & neighbours[v], excluded & neighbours[v])
            candidates = candidates - {v}
            excluded = excluded | {v}

    if n:
        expand(frozenset(), set(range(n)), set())
    return tuple(sorted(found, key=lambda p: sorted(p)))


class PhaseScheduler:
    """The active phase across queries. ``update(now_s, demand, wait_s)`` once per query."""

    def __init__(self, phases: tuple[frozenset[int], ...], n_movements: int,
                 settings: PhaseSettings | None = None) -> None:
        if not phases:
            raise ValueError("PhaseScheduler needs at least one phase")
        covered = frozenset().union(*phases)
        if covered != frozenset(range(n_movements)):
            missing = sorted(set(range(n_movements)) - covered)
            raise ValueError(f"phases must cover every movement; movements {missing} are in none")
        self.phases = phases
        self.n_movements = n_movements
        self.settings = settings or PhaseSettings()
        self.active: int | None = None      # index into phases
        self.started_s = -math.inf
        # green_from_crossing: when the maximum green counts from (None: a movement the active
        # phase newly serves has no vehicle past its stop line yet), and those still without one
        self.green_from_s: float | None = -math.inf
        self._pending = np.zeros(n_movements, dtype=bool)
        self.switches = 0
        # of them, switches made for a starving movement before the active phase's own end (only
        # with ``starving_preempts``): where this stays 0, turning it off plans the same
        self.preemptions = 0
        self._members = np.zeros((len(phases), n_movements), dtype=bool)
        for p, movements in enumerate(phases):
            self._members[p, list(movements)] = True

    def allowed(self) -> np.ndarray:
        """(n_movements,) bool: the movements of the active phase (none before the first update)."""
        if self.active is None:
            return np.zeros(self.n_movements, dtype=bool)
        return self._members[self.active].copy()

    def update(self, now_s: float, demand: np.ndarray, wait_s: np.ndarray,
               crossing: np.ndarray | None = None) -> np.ndarray:
        """Advance to ``now_s`` given each movement's demand (vehicles) and longest wait (s);
        returns ``allowed()``. ``crossing`` (bool per movement: a vehicle of it is past its stop line,
        not yet clear of the junction) is needed only with ``green_from_crossing``."""
        if not math.isfinite(now_s):
            raise ValueError(f"now_s must be finite, got {now_s}")
        demand = np.asarray(demand, dtype=float)
        wait_s = np.asarray(wait_s, dtype=float)
        if demand.shape != (self.n_movements,) or wait_s.shape != (self.n_movements,):
            raise ValueError(f"demand and wait_s must have shape ({self.n_movements},), "
                             f"got {demand.shape} and {wait_s.shape}")
        s = self.settings
        if s.green_from_crossing:
            if crossing is None:
                raise ValueError("green_from_crossing needs each movement's crossing flags")
            crossing = np.asarray(crossing, dtype=bool)
            if crossing.shape != (self.n_movements,):
                raise ValueError(f"crossing must have shape ({self.n_movements},), got {crossing.shape}")
        if now_s < self.started_s:
            self.started_s = now_s          # the clock went back (a replay restarted): restart the green
            if self.green_from_s is not None:
                self.green_from_s = min(self.green_from_s, now_s)
        has = demand > 0
        if self.active is None:
            if has.any():
                self._switch(self._best(has, demand, wait_s, has), now_s, has)
            return self.allowed()
        if self.green_from_s is None:
            self._pending &= ~crossing
            if not self._pending.any() or now_s - self.started_s >= s.max_clearance_s:
                self.green_from_s = now_s
        green = now_s - self.started_s
        mine = self._members[self.active]
        outside = has & ~mine
        if green < s.min_green_s or not outside.any():
            return self.allowed()
        starving = outside & (wait_s >= s.max_wait_s)
        maxed = self.green_from_s is not None and now_s - self.green_from_s >= s.max_green_s
        due = not (has & mine).any() or maxed     # gap-out or max-out
        if starving.any() and (due or s.starving_preempts):
            # the longest-waiting starving movement is served next
            k = int(np.argmax(np.where(starving, wait_s, -np.inf)))
            self.preemptions += int(not due)
            self._switch(self._best(has, demand, wait_s, np.arange(self.n_movements) == k), now_s, has)
        elif due:
            self._switch(self._best(has, demand, wait_s, outside), now_s, has)
        return self.allowed()

    def _best(self, has: np.ndarray, demand: np.ndarray, wait_s: np.ndarray, serve: np.ndarray) -> int:
        """The phase with the most demand among those that serve a movement of ``serve`` (ties: the
        longer total wait, then the lower index)."""
        rows = np.nonzero(self._members[:, serve].any(axis=1))[0]
        score = (self._members[rows] * np.where(has, demand, 0.0)).sum(axis=1)
        waited = (self._members[rows] * np.where(has, wait_s, 0.0)).sum(axis=1)
        return int(rows[np.lexsort((rows, -waited, -score))[0]])

    def _switch(self, phase: int, now_s: float, has: np.ndarray) -> None:
        before = self.allowed()
        if phase != self.active:
            self.switches += int(self.active is not None)
            self.active = phase
        self.started_s = now_s
        self.green_from_s = now_s
        if self.settings.green_from_crossing:
            self._pending = self._members[phase] & ~before & has
            if self._pending.any():
                self.green_from_s = None
