"""Space-time windows on the conflict zones: who crosses each zone when, booked upstream.

A vehicle gets its crossing as soon as the planner sees it on an incoming lane, not at the stop
line: for every conflict zone on its movement (``ZoneTable``: the stretch of the movement where a
body comes within the footprint gap of another movement) a time window ``[t_in, t_out]`` during
which its front is inside the zone. Windows of two vehicles on the same zone are disjoint with a
margin ``margin_s``; vehicles of one movement, or of movements that share no zone, cross together.
The window comes from an analytic speed profile (``planner_node.windows.profiles``): the earliest
arrival at the first zone whose windows are all free, reached by slowing upstream so that the
vehicle arrives at speed; only a delay no cruise speed above ``MIN_CRUISE_MPS`` can absorb makes
the profile stop at the line (counted: ``SlotView.stopping``).

Bookings are kept across queries and only redone when needed (incremental): a new vehicle, a
vehicle that no longer makes its booked arrival from where it is now, a vehicle whose updated
windows now overlap another's, and a vehicle behind one of these on its lane whose booking no
longer keeps behind the new one (or now overlaps a window). A vehicle that can no longer stop
comfortably before its first zone (``committed``) keeps the profile it can drive and evicts the
uncommitted bookings it overlaps; they are booked again after it.

Order and batching: bookings are made in the order of ``order_key``: committed vehicles first,
then every vehicle after the vehicle ahead of it on its lane, then by the policy:
``fcfs`` books by free-flow arrival time (first come, first served);
``batch`` books, among the vehicles to book, the platoons of a movement together: a vehicle
whose movement already has a booking in the last ``batch_window_s`` before its own free arrival
(its platoon is crossing) is booked before vehicles of other movements, unless one of those has
waited (been delayed by its booking) more than ``max_delay_s``.

Why the junction cannot lock up: every booked vehicle holds a profile it can drive from its
current state that enters and leaves every zone of its movement inside its own windows, and
windows on a zone are disjoint. A vehicle never waits inside a zone (a stop profile stops at the
line, before every zone), so whatever it waits for is a vehicle whose window on that zone comes
earlier, and windows are ordered in time: a cycle of waits would need a window earlier than
itself. A vehicle that falls behind its booking is booked again later, which only moves it after
windows that exist; vehicles behind it on its lane follow it. The walk
(``planner_node.safety.fallback``) is the safety layer: whatever this module books, every executed
trajectory is checked against everything committed before it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from planner_node.windows.profiles import (
    MIN_CRUISE_MPS,
    Limits,
    Profile,
    cruise_arrival_s,
    cruise_profile,
    stop_distance_m,
    stop_profile,
)

POLICIES = ("batch", "fcfs")


@dataclass(frozen=True)
class WindowSettings:
    margin_s: float = 0.15         # free time between two windows on one zone
    headway_s: float = 1.2         # lane followers: entry at least this long after the vehicle ahead
    follow_gap_m: float = 2.5      # lane followers: bumper gap the profiles keep (besides the headway)
    arrive_tolerance_s: float = 0.3  # a vehicle keeps its booking while it can arrive this close to it
    on_profile_m: float = 1.0       # a vehicle this close to its booked profile (and ...
    on_profile_mps: float = 0.5     # ... this close in speed) keeps the profile as it is
    max_book_ahead_s: float = 300.0  # no window further than this ahead (then it stops and waits)
    policy: str = "fcfs"
    batch_window_s: float = 4.0     # batch: a platoon crosses while its bookings are this close
    batch_gain_s: float = 1.0       # batch: going first must gain at least this much
    max_delay_s: float = 30.0       # batch: a vehicle delayed this much is not moved back any more ...
    max_evictions: int = 2          # ... nor one moved back this often (a bounded wait)
    limits: Limits = field(default_factory=Limits)

    def __post_init__(self) -> None:
        for name in ("margin_s", "headway_s", "follow_gap_m", "arrive_tolerance_s", "batch_window_s",
                     "max_delay_s", "on_profile_m", "on_profile_mps", "batch_gain_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"WindowSettings.{name} must be >= 0 and finite, got {v}")
        if not (math.isfinite(self.max_book_ahead_s) and self.max_book_ahead_s > 0):
            raise ValueError(f"WindowSettings.max_book_ahead_s must be > 0, got {self.max_book_ahead_s}")
        if not (isinstance(self.max_evictions, int) and self.max_evictions >= 0):
            raise ValueError(f"WindowSettings.max_evictions must be an integer >= 0, "
                             f"got {self.max_evictions!r}")
        if self.policy not in POLICIES:
            raise ValueError(f"WindowSettings.policy must be one of {', '.join(POLICIES)}, "
                             f"got {self.policy!r}")


@dataclass(frozen=True)
class Approach:
    """One vehicle as the booking sees it (from the query's intake)."""

    vehicle_id: str
    movement: int          # index in the ZoneTable, -1: no movement ahead (past the junction)
    u_m: float             # front's progress along the movement, from the junction entry
    v_mps: float
    v_limit_mps: float
    lane_id: str
    leader: int = -1       # index (in the same list) of the vehicle ahead on its lane, -1: none
    leader_length_m: float = 5.0


@dataclass(eq=False)
class Booking:
    vehicle_id: str
    movement: int
    t0_s: float                       # the absolute time the profile's t = 0 is
    profile: Profile
    arrival_s: float                  # absolute time at the first zone
    windows: dict[int, tuple[float, float]]   # other movement -> absolute (t_in, t_out) on that zone
    free_arrival_s: float             # when it would have arrived unhindered (the delay it was given)
    committed: bool = False

    @property
    def stops(self) -> bool:
        return self.profile.stops

    def u_at(self, t_abs_s: np.ndarray | float) -> np.ndarray:
        return self.profile.u_at(np.asarray(t_abs_s, dtype=float) - self.t0_s)


@dataclass(frozen=True, eq=False)
class SlotView:
    """What one query's vehicles get (arrays in the order of the query's approaches)."""

    profiles: tuple[Profile | None, ...]   # the booked (or free) profile, t = 0 at the query
    order_key_s: np.ndarray    # (n,) the walk's order: vehicles past the junction first, then by arrival
    first_in_s: np.ndarray     # (n,) seconds from now to the first window's start (inf: no zone ahead)
    booked: np.ndarray         # (n,) bool
    stopping: np.ndarray       # (n,) bool: the booked profile stops at the line
    changed: np.ndarray        # (n,) bool: booked (again) by this query
    rebooked_now: int          # bookings (re)made by this query
    kept_now: int              # bookings kept as they were
    evicted_now: int           # uncommitted bookings evicted by a committed vehicle


class SlotBook:
    """The bookings across queries. ``update(now_s, approaches)`` once per query."""

    def __init__(self, zone_in: np.ndarray, zone_out: np.ndarray, stop_u_m: np.ndarray,
                 clear_u_m: np.ndarray, cruise_mps: np.ndarray, exit_u_m: np.ndarray,
                 settings: WindowSettings) -> None:
        self.zone_in, self.zone_out = np.asarray(zone_in, float), np.asarray(zone_out, float)
        self.stop_u_m, self.clear_u_m = np.asarray(stop_u_m, float), np.asarray(clear_u_m, float)
        self.cruise_mps, self.exit_u_m = np.asarray(cruise_mps, float), np.asarray(exit_u_m, float)
        self.settings = settings
        n = len(self.zone_in)
        self._others = [np.nonzero(np.isfinite(self.zone_in[k]))[0] for k in range(n)]
        # per movement: (other movement, zone entry, zone exit) as Python numbers, for _windows
        self._zones_of = [[(int(j), float(self.zone_in[k, j]), float(self.zone_out[k, j])) for j in js]
                          for k, js in enumerate(self._others)]
        self._first_u = np.array([self.zone_in[k][self._others[k]].min() if len(self._others[k]) else np.inf
                                  for k in range(n)])
        self.bookings: dict[str, Booking] = {}
        self._fresh: set[str] = set()         # ids booked (again) by the current query
        self._index: dict[int, list[Booking]] | None = None   # bookings by movement (occupancy checks)
        self._evictions: dict[str, int] = {}    # how often each vehicle was moved back
        self.rebooked_total = 0
        self.stopping_total = 0
        self.evicted_total = 0

    # --- profiles -------------------------------------------------------------------------
    def _free(self, a: Approach) -> Profile:
        k = a.movement
        go = self._first_u[k] if k >= 0 and np.isfinite(self._first_u[k]) else 0.0
        exit_u = self.exit_u_m[k] if k >= 0 else a.u_m
        v_x = self.cruise_mps[k] if k >= 0 else a.v_limit_mps
        return cruise_profile(a.u_m, a.v_mps, a.v_limit_mps, go, exit_u, v_x, a.v_limit_mps,
                              self.settings.limits)

    def _committed(self, a: Approach) -> bool:
        k = a.movement
        room = self.stop_u_m[k] - a.u_m
        return bool(room < stop_distance_m(a.v_mps, self.settings.limits.stop_decel_mps2))

    def _profile_arriving(self, a: Approach, tau_s: float) -> Profile:
        """The profile from ``a``'s state whose front reaches its first zone ``tau_s`` from now (or as
        close after it as the family allows; never before the fastest)."""
        k, lim = a.movement, self.settings.limits
        go, exit_u, v_x = self._first_u[k], self.exit_u_m[k], self.cruise_mps[k]

        def arrival(v_c: float) -> float:
            return cruise_arrival_s(a.u_m, a.v_mps, v_c, go, v_x, a.v_limit_mps, lim)

        def cruise(v_c: float) -> Profile:
            return cruise_profile(a.u_m, a.v_mps, v_c, go, exit_u, v_x, a.v_limit_mps, lim)

        if arrival(a.v_limit_mps) >= tau_s - 1e-6:
            return cruise(a.v_limit_mps)
        t_slow = arrival(MIN_CRUISE_MPS)
        if t_slow >= tau_s or self._committed(a):
            if t_slow < tau_s:
                return cruise(MIN_CRUISE_MPS)
            lo, hi = MIN_CRUISE_MPS, a.v_limit_mps
            while hi - lo > 0.01:
                mid = 0.5 * (lo + hi)
                if arrival(mid) > tau_s:
                    lo = mid
                else:
                    hi = mid
            return cruise(lo)       # the slower end: never before tau_s
        u_stop = self.stop_u_m[k]
        base = stop_profile(a.u_m, a.v_mps, u_stop, 0.0, exit_u, v_x, a.v_limit_mps, lim)
        t_stop = float(base.t_s[np.nonzero(base.v_mps <= 1e-9)[0][-1]]) if (base.v_mps <= 1e-9).any() else 0.0
        t_go = max(t_stop, tau_s - (float(base.t_at(go)) - t_stop))
        return stop_profile(a.u_m, a.v_mps, u_stop, t_go, exit_u, v_x, a.v_limit_mps, lim)

    def _windows(self, k: int, prof: Profile, t0: float) -> dict[int, tuple[float, float]]:
        at = prof.t_at
        return {j: (at(u_in) + t0, at(u_out) + t0) for j, u_in, u_out in self._zones_of[k]}

    # --- conflicts ------------------------------------------------------------------------
    def _earliest(self, a: Approach, tau_s: float, now_s: float, lead: Profile | None,
                  lead_t0: float, skip: set[str] = frozenset()) -> Profile:
        """The earliest profile from ``tau_s`` on whose windows are all free.

        With the windows of a profile written as offsets from its arrival T at the first zone,
        every booked window on a shared zone forbids an open interval of T; one sweep over them,
        sorted, gives the earliest free T. The offsets change a little with T (a later arrival is
        a slower one), so the profile of that T is checked again, a few rounds at most."""
        k, s = a.movement, self.settings
        m = s.margin_s
        by_mov = self._by_movement()
        go = self._first_u[k]
        prof = self._profile_arriving(a, tau_s)
        for _ in range(16):
            base = now_s + float(prof.t_at(go))
            forbidden = []
            for j, (t_in, t_out) in self._windows(k, prof, now_s).items():
                a_z, b_z = t_in - base, t_out - base
                for other in by_mov.get(j, ()):
                    w = other.windows.get(k)
                    if w is None or other.vehicle_id == a.vehicle_id or other.vehicle_id in skip:
                        continue
                    hi = w[1] + m - a_z
                    if hi > base:
                        forbidden.append((w[0] - m - b_z, hi))
            t_free = base
            for lo, hi in sorted(forbidden):
                if lo < t_free < hi:
                    t_free = hi
            behind = self._behind_leader_s(a, prof, now_s, lead, lead_t0)
            if t_free <= base + 1e-6 and behind <= 0:
                return prof
            # ask for the arrival that much later than the one asked for this round (the family
            # may arrive a little before what it is asked for)
            tau_s += max(t_free, base + behind) - base + 1e-3
            if tau_s > s.max_book_ahead_s:
                return prof
            prof = self._profile_arriving(a, tau_s)
        return prof

    def _overlaps(self, b: Booking, skip: set[str]) -> list[Booking]:
        m = self.settings.margin_s
        out = []
        by_mov = self._by_movement()
        for j, mine in b.windows.items():
            for other in by_mov.get(j, ()):
                if other.vehicle_id in skip or other.vehicle_id == b.vehicle_id:
                    continue
                w = other.windows.get(b.movement)
                if w is not None and mine[0] < w[1] + m and w[0] < mine[1] + m:
                    out.append(other)
        return out

    def _behind_leader_s(self, a: Approach, prof: Profile, t0: float, lead: Profile | None,
                         lead_t0: float) -> float:
        """How much later ``prof`` must be to stay behind its lane leader's profile (0: it does)."""
        if lead is None:
            return 0.0
        s = self.settings
        gap = a.leader_length_m + s.follow_gap_m
        # headway at the junction entry, and the bumper gap over the approach
        t_me = float(prof.t_at(0.0)) + t0
        t_lead = float(lead.t_at(0.0)) + lead_t0
        need = max(0.0, t_lead + s.headway_s - t_me) if math.isfinite(t_lead) else 0.0
        tt = np.arange(0.0, max(t_me - t0, 0.0) + 2.0, 0.5)
        u_me = prof.u_at(tt)
        u_lead = lead.u_at(tt + t0 - lead_t0)
        bad = u_me > u_lead - gap
        if bad.any():
            need = max(need, 0.3)
        return need

    # --- the query ------------------------------------------------------------------------
    def update(self, now_s: float, approaches: list[Approach]) -> SlotView:
        if not math.isfinite(now_s):
            raise ValueError(f"SlotBook.update needs a finite time, got {now_s!r}")
        s = self.settings
        self._fresh: set[str] = set()
        self._index = None
        present = {a.vehicle_id: i for i, a in enumerate(approaches)}
        # forget bookings of vehicles gone or wholly past their movement's zones
        for vid in list(self.bookings):
            i = present.get(vid)
            if i is None:
                del self.bookings[vid]
                self._evictions.pop(vid, None)
                continue
            a = approaches[i]
            if a.movement != self.bookings[vid].movement or a.u_m > self.clear_u_m[a.movement]:
                del self.bookings[vid]
        needs: set[int] = set()
        for i, a in enumerate(approaches):
            k = a.movement
            if k < 0 or not np.isfinite(self._first_u[k]) or a.u_m > self.clear_u_m[k]:
                continue
            b = self.bookings.get(a.vehicle_id)
            if b is None:
                needs.add(i)
                continue
            # can it still make its arrival from where it is?
            if a.u_m >= self._first_u[k]:
                continue                    # inside its zones already: nothing to change
            dt_b = now_s - b.t0_s
            if (abs(float(b.profile.u_at(dt_b)) - a.u_m) <= s.on_profile_m
                    and abs(float(b.profile.v_at(dt_b)) - a.v_mps) <= s.on_profile_mps):
                continue                    # on its profile: the booking stands as it is
            prof = self._profile_arriving(a, b.arrival_s - now_s)
            arrive = float(prof.t_at(self._first_u[k])) + now_s
            if abs(arrive - b.arrival_s) > s.arrive_tolerance_s:
                needs.add(i)
                continue
            b.t0_s, b.profile, b.windows = now_s, prof, self._windows(k, prof, now_s)
        # a vehicle whose updated windows overlap another's is booked again (the later of the two)
        self._index = None
        for i, a in enumerate(approaches):
            b = self.bookings.get(a.vehicle_id)
            if b is None or i in needs:
                continue
            for other in self._overlaps(b, set()):
                j = present.get(other.vehicle_id)
                later = i if b.arrival_s >= other.arrival_s else j
                if later is not None and not self.bookings[approaches[later].vehicle_id].committed:
                    needs.add(later)
        # the followers of a vehicle booked again are checked against its new booking in _book
        for i in needs:
            self.bookings.pop(approaches[i].vehicle_id, None)
        self._index = None
        kept = sum(1 for a in approaches if a.vehicle_id in self.bookings)
        evicted = self._book(now_s, approaches, needs)
        rebooked = len(needs) + evicted
        self.rebooked_total += rebooked
        self.evicted_total += evicted
        self._index = None
        return self._view(now_s, approaches, rebooked, kept - evicted, evicted)

    # --- what the vehicles really drive ---------------------------------------------------
    def occupancy_clear(self, vehicle_id: str, occupancy: dict[int, tuple[float, float]],
                        margin_s: float) -> bool:
        """Whether a trajectory's zone occupancy (other movement -> absolute (t_in, t_out)) keeps
        ``margin_s`` from every other booked vehicle's window on the same zones."""
        b = self.bookings.get(vehicle_id)
        if b is None:
            return True
        by_mov = self._by_movement()
        for j, (t_in, t_out) in occupancy.items():
            for other in by_mov.get(j, ()):
                w = other.windows.get(b.movement)
                if other.vehicle_id != vehicle_id and w is not None and t_in < w[1] + margin_s \
                        and w[0] < t_out + margin_s:
                    return False
        return True

    def commit_occupancy(self, vehicle_id: str, occupancy: dict[int, tuple[float, float]]) -> None:
        """The vehicle drives this occupancy: its windows become it (others book around what is
        executed, not around the profile it was booked with)."""
        b = self.bookings.get(vehicle_id)
        if b is not None:
            b.windows.update(occupancy)
            self._index = None

    def _by_movement(self) -> dict[int, list[Booking]]:
        if self._index is None:
            idx: dict[int, list[Booking]] = {}
            for b in self.bookings.values():
                idx.setdefault(b.movement, []).append(b)
            self._index = idx
        return self._index

    def _book(self, now_s: float, approaches: list[Approach], needs: set[int]) -> int:
        free_arr: dict[int, float] = {}
        committed: dict[int, bool] = {}
        pending: set[int] = set()
        present = {a.vehicle_id: i for i, a in enumerate(approaches)}
        followers: dict[int, list[int]] = {}
        for i, a in enumerate(approaches):
            if a.leader >= 0:
                followers.setdefault(a.leader, []).append(i)

        def add(i: int, first_free_s: float | None = None) -> None:
            a = approaches[i]
            pending.add(i)
            free_arr[i] = (first_free_s if first_free_s is not None
                           else float(self._free(a).t_at(self._first_u[a.movement])) + now_s)
            committed[i] = self._committed(a)

        def evict(other: Booking) -> int:
            """Take ``other`` (and the vehicles behind it on its lane) out: booked again after."""
            out = 0
            stack = [other.vehicle_id]
            while stack:
                vid = stack.pop()
                b = self.bookings.pop(vid, None)
                j = present.get(vid)
                if b is None or j is None:
                    continue
                self._index = None
                self._evictions[vid] = self._evictions.get(vid, 0) + 1
                out += 1
                add(j, b.free_arrival_s)
                stack.extend(approaches[f].vehicle_id for f in followers.get(j, ()))
            return out

        for i in needs:
            add(i)
        done: set[int] = set()
        evicted = 0
        while pending:
            i = self._next(approaches, pending, done, free_arr, committed, now_s)
            pending.discard(i)
            a = approaches[i]
            k = a.movement
            lead_prof, lead_t0 = None, now_s
            if a.leader >= 0:
                lb = self.bookings.get(approaches[a.leader].vehicle_id)
                if lb is not None:
                    lead_prof, lead_t0 = lb.profile, lb.t0_s
                elif a.leader not in pending:
                    lead_prof = self._free(approaches[a.leader])
            tau = max(free_arr[i] - now_s, 0.0)
            yield_to: list[Booking] = []
            if committed[i]:
                prof = self._profile_arriving(a, tau)
            else:
                prof = self._earliest(a, tau, now_s, lead_prof, lead_t0)
                movable = self._movable(a, free_arr[i], done, approaches)
                if movable:
                    # batching: a vehicle of the platoon that is crossing goes before vehicles of
                    # other movements booked after its own free arrival that can still wait
                    first = self._earliest(a, tau, now_s, lead_prof, lead_t0, skip=movable)
                    go = self._first_u[k]
                    if float(first.t_at(go)) < float(prof.t_at(go)) - self.settings.batch_gain_s:
                        behind = self._overlaps_profile(k, first, now_s, movable)
                        wins = self._windows(k, first, now_s)
                        if all(self._can_wait(approaches[present[b.vehicle_id]], b, wins, now_s)
                               for b in behind):
                            prof, yield_to = first, behind
            wins = self._windows(k, prof, now_s)
            booking = Booking(a.vehicle_id, k, now_s, prof, float(prof.t_at(self._first_u[k])) + now_s, wins,
                              free_arr[i], committed[i])
            for other in yield_to:
                evicted += evict(other)
            self.bookings[a.vehicle_id] = booking
            self._index = None
            self._fresh.add(a.vehicle_id)
            done.add(i)
            if prof.stops:
                self.stopping_total += 1
            if committed[i]:
                for other in self._overlaps(booking, set()):
                    if not other.committed:
                        evicted += evict(other)
            # a follower keeps its booking while it stays behind this one and clear of every window
            for f in followers.get(i, ()):
                fb = self.bookings.get(approaches[f].vehicle_id)
                if fb is None or f in pending or fb.committed:
                    continue
                mine = _shifted(fb.profile, now_s - fb.t0_s)
                if (self._behind_leader_s(approaches[f], mine, now_s, prof, now_s) > 0
                        or self._overlaps(fb, set())):
                    del self.bookings[fb.vehicle_id]
                    self._index = None
                    needs.add(f)
                    add(f)
        return evicted

    def _movable(self, a: Approach, free_arrival_s: float, done: set[int],
                 approaches: list[Approach]) -> set[str]:
        """With the batch policy: the bookings ``a`` may go before, when ``a``'s movement has a
        platoon crossing (one of its bookings arrives within ``batch_window_s`` before ``a``'s free
        arrival): uncommitted vehicles of other movements whose free arrival is later than ``a``'s,
        whose delay so far is below ``max_delay_s`` and that were moved fewer than
        ``max_evictions`` times, and not booked by this query already."""
        s = self.settings
        if s.policy != "batch":
            return set()
        by_mov = self._by_movement()
        platoon = any(free_arrival_s - s.batch_window_s <= b.arrival_s <= free_arrival_s + 1e-6
                      for b in by_mov.get(a.movement, ()))
        if not platoon:
            return set()
        booked_now = {approaches[i].vehicle_id for i in done}
        out = set()
        for j in self._others[a.movement]:
            for b in by_mov.get(int(j), ()):
                if (not b.committed and b.free_arrival_s > free_arrival_s
                        and b.arrival_s - b.free_arrival_s < s.max_delay_s
                        and self._evictions.get(b.vehicle_id, 0) < s.max_evictions
                        and b.vehicle_id not in booked_now):
                    out.add(b.vehicle_id)
        return out

    def _can_wait(self, a: Approach, b: Booking, ahead: dict[int, tuple[float, float]], now_s: float) -> bool:
        """Whether ``b`` can let windows ``ahead`` go first without stopping: its arrival, later by
        what it would have to give way, is still one an approach above ``MIN_CRUISE_MPS`` makes."""
        m = self.settings.margin_s
        delay = 0.0
        for j, mine in b.windows.items():
            w = ahead.get(j)
            if w is not None and mine[0] < w[1] + m and w[0] < mine[1] + m:
                delay = max(delay, w[1] + m - mine[0])
        k, lim = a.movement, self.settings.limits
        slowest = cruise_arrival_s(a.u_m, a.v_mps, MIN_CRUISE_MPS, self._first_u[k], self.cruise_mps[k],
                                   a.v_limit_mps, lim)
        return b.arrival_s - now_s + delay <= slowest

    def _overlaps_profile(self, k: int, prof: Profile, now_s: float, among: set[str]) -> list[Booking]:
        probe = Booking("", k, now_s, prof, 0.0, self._windows(k, prof, now_s), 0.0)
        return [b for b in self._overlaps(probe, set()) if b.vehicle_id in among]

    def _next(self, approaches: list[Approach], pending: set[int], done: set[int], free_arr: dict[int, float],
              committed: dict[int, bool], now_s: float) -> int:
        """The next vehicle to book: committed first; never before the vehicle ahead on its lane;
        then by the policy (see the module docstring)."""
        ready = [i for i in pending if approaches[i].leader not in pending]
        if not ready:
            ready = list(pending)
        forced = [i for i in ready if committed[i]]
        if forced:
            return min(forced, key=lambda i: free_arr[i])
        first = min(ready, key=lambda i: free_arr[i])
        if self.settings.policy == "fcfs":
            return first
        s = self.settings
        # a movement whose platoon is crossing: it has a booking whose arrival lies just before
        latest: dict[int, float] = {}
        for b in self.bookings.values():
            latest[b.movement] = max(latest.get(b.movement, -math.inf), b.arrival_s)
        in_platoon = [i for i in ready
                      if free_arr[i] - latest.get(approaches[i].movement, -math.inf) <= s.batch_window_s
                      and free_arr[i] - free_arr[first] <= s.batch_window_s]
        starving = [i for i in ready if now_s - free_arr[i] > s.max_delay_s]
        if in_platoon and not starving:
            return min(in_platoon, key=lambda i: free_arr[i])
        return first

    def _view(self, now_s: float, approaches: list[Approach], rebooked: int, kept: int,
              evicted: int) -> SlotView:
        n = len(approaches)
        profiles: list[Profile | None] = []
        key = np.zeros(n)
        first_in = np.full(n, np.inf)
        booked = np.zeros(n, dtype=bool)
        stopping = np.zeros(n, dtype=bool)
        changed = np.array([a.vehicle_id in self._fresh for a in approaches], dtype=bool)
        for i, a in enumerate(approaches):
            b = self.bookings.get(a.vehicle_id)
            if b is None:
                prof = self._free(a)
                profiles.append(prof)
                # past the junction (or crossing nothing): before every booked vehicle, furthest first
                key[i] = -1e6 - a.u_m if a.movement < 0 else float(prof.t_at(0.0))
                continue
            if b.t0_s != now_s:
                b.profile = _shifted(b.profile, now_s - b.t0_s)
                b.t0_s = now_s
            profiles.append(b.profile)
            booked[i] = True
            stopping[i] = b.stops
            key[i] = b.arrival_s - now_s
            if b.windows:
                first_in[i] = min(w[0] for w in b.windows.values()) - now_s
        return SlotView(tuple(profiles), key, first_in, booked, stopping, changed, rebooked, kept, evicted)


def _shifted(prof: Profile, dt_s: float) -> Profile:
    """The same motion with t = 0 moved ``dt_s`` later."""
    if dt_s == 0:
        return prof
    t = prof.t_s - dt_s
    k = int(np.clip(np.searchsorted(t, 0.0, side="right") - 1, 0, len(t) - 1))
    u0, v0 = float(prof.u_at(dt_s)), float(prof.v_at(dt_s))
    ts = np.concatenate([[0.0], t[k + 1:]])
    us = np.concatenate([[u0], prof.u_m[k + 1:]])
    vs = np.concatenate([[v0], prof.v_mps[k + 1:]])
    return Profile(ts, us, vs, prof.a_mps2[k:].copy(), prof.stops)
