"""Run metrics, the same code for every controller, computed only from StateSnapshots.

Because the input is only ``StateSnapshot`` (plus the departed/arrived ids and the ids, or the
number, of the vehicles waiting to enter), the metrics of a run can be recomputed later from a recorded bag.

Definitions (docs/scenarios-and-metrics.md has the reasoning):
- time loss (SUMO's definition): each step a vehicle is in the network it accumulates
  ``dt * (1 - v / v_allowed)``, v its speed after the step and v_allowed the speed limit of the
  lane it is on (internal junction lanes have their own, curvature-limited, limits). Depart delay
  (time waiting to be inserted) is NOT part of it, as in SUMO's tripinfo.
- depart delay: insertion time - planned depart time. A vehicle in the snapshot of step k was
  inserted at time ``(k - 1) * dt`` (SUMO inserts at the start of the step).
- total delay: over every vehicle whose planned departure has passed (departed or still waiting
  to enter), its depart delay (so far, for a waiting one) plus its time loss (so far); under
  saturation this compares controllers fairly where time loss alone does not (a controller that
  holds fewer vehicles inside the network moves their waiting from time loss to depart delay).
- potential collisions: vehicle footprints are oriented rectangles (SUMO position = front bumper
  centre, heading, length, width); a pair whose rectangles are closer than ``gap_threshold_m``
  (1.5 m) is a violation, counted once per contiguous episode of that pair. Every pair counts
  alike for every controller; queued vehicles stand at SUMO's minGap (2.5 m), so they are not
  violations, and side-by-side vehicles in adjacent 3.5 m lanes are 1.7 m apart.
- abrupt decelerations: (v_prev - v) / dt at or above ``abrupt_decel_mps2`` (9 m/s^2, SUMO's
  passenger emergencyDecel: SUMO-driven cars brake at exactly that cap in an emergency, so a strict
  ">" would count them by float rounding), counted once per episode per vehicle, with v the
  EXECUTED speed: SUMO's speed while it agrees with the displacement / dt; from the first step
  where the two differ by more than ``DISPLACEMENT_NOISE_MPS`` the vehicle counts as placed (by
  moveToXY) and its displacement / dt is its speed (that first step compares displacement with
  displacement). After moveToXY SUMO's reported speed never drops faster than 9 m/s^2 even when
  the placement does, on entering a junction-internal lane it is clamped to that lane's speed, and
  on curved internal lanes it is measured along the lane shape, so only the displacement shows the
  executed motion; mixing the two series step by step read 0.5 m/s differences as 9 m/s^2 brakes.
  A sideways jump of more than ``LANE_CHANGE_JUMP_M`` in one step (SUMO's instantaneous lane
  change) counts only its part along the heading. SUMO-driven cars whose displacement differs at a
  lane transition (up to ~0.34 m/s) count as placed too: their displacement is their motion.
- stops: per vehicle, from the same executed speed as the decelerations. A stop is counted when it
  falls below ``STOP_SPEED_MPS`` (0.1 m/s) after having been above ``STOP_RESUME_MPS`` (1 m/s) since
  the vehicle's last stop or since it entered. The hysteresis makes standing for many steps, or
  creeping forward in a queue below 1 m/s, one stop; a vehicle inserted at rest has not moved yet,
  so its wait before it first drives is no stop (it counts once it has driven above 1 m/s and
  fallen below 0.1 m/s again). This mirrors SUMO's tripinfo ``waitingCount`` (which counts every
  fall to 0.1 m/s, also a vehicle inserted at rest) but is computed alike for vehicles that SUMO
  drives and vehicles placed by moveToXY. ``stops_per_vehicle``, ``never_stopped_share`` and
  ``stopped_vehicles`` are over every vehicle that entered the network (the population of
  ``mean_time_loss_s``; vehicles still active at the end count with their stops so far).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, replace

import numpy as np

from dsip_ros.types import IntersectionMap, StateSnapshot

GAP_THRESHOLD_M = 1.5
ABRUPT_DECEL_MPS2 = 9.0
TIMESERIES_PERIOD_S = 10.0
MAX_EVENTS = 100           # abrupt-deceleration episodes listed by vehicle and time in the result
# a reported speed this far from displacement / dt marks a vehicle as placed (its displacement is its
# speed from then on). SUMO-driven cars reach ~0.34 m/s at lane transitions (lane lengths differ from
# their shape lengths; 4- and 8-lane MedD) and then count as placed too, which is harmless: their
# displacement is their motion. Vehicles moved by moveToXY differ by ~0.3 m/s in the first step of a
# new plan, which 0.5 m/s missed (a 6 m/s^2 planned brake then read as 9 m/s^2).
DISPLACEMENT_NOISE_MPS = 0.2
STOP_SPEED_MPS = 0.1      # executed speed below this is a stop (SUMO's halting speed)...
STOP_RESUME_MPS = 1.0     # ...counted only after the vehicle was above this since its last stop / entry
LANE_CHANGE_JUMP_M = 1.0   # sideways per step: SUMO's instantaneous lane change (lanes are >= 3 m apart)
_BROAD_MARGIN_M = 3.0   # pairs are examined exactly when their footprints may be within this


# --- footprint geometry (pure, vectorised) ---------------------------------------------------

def footprint_corners(x: np.ndarray, y: np.ndarray, heading_rad: np.ndarray, length_m: np.ndarray,
                      width_m: np.ndarray) -> np.ndarray:
    """(N, 4, 2) rectangle corners; (x, y) is the front bumper centre."""
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    hw = np.asarray(width_m, dtype=float) / 2.0
    ln = np.asarray(length_m, dtype=float)
    fx, fy = -s * hw, c * hw                     # left normal * half width
    bx, by = x - c * ln, y - s * ln              # rear centre
    return np.stack([
        np.stack([x + fx, y + fy], -1), np.stack([x - fx, y - fy], -1),
        np.stack([bx - fx, by - fy], -1), np.stack([bx + fx, by + fy], -1),
    ], axis=1)


def _frame_terms(corners: np.ndarray, other: np.ndarray):
    """Corners of ``other`` in the rectangle frame of ``corners`` (both (P, 4, 2)).

    Returns local (u, v) of the other's corners (P, 4) and the half extents (P,) of ``corners``.
    """
    centre = corners.mean(axis=1)                              # (P, 2)
    across = corners[:, 1] - corners[:, 0]                     # front-left -> front-right
    along = corners[:, 0] - corners[:, 3]                      # rear-left -> front-left
    half_w = np.sqrt((across * across).sum(-1)) / 2.0
    half_l = np.sqrt((along * along).sum(-1)) / 2.0
    e_w = across / np.maximum(2.0 * half_w, 1e-12)[:, None]
    e_l = along / np.maximum(2.0 * half_l, 1e-12)[:, None]
    d = other - centre[:, None, :]
    u = (d * e_l[:, None, :]).sum(-1)
    v = (d * e_w[:, None, :]).sum(-1)
    return u, v, half_l, half_w


def rectangle_gaps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance between paired rectangles (P, 4, 2 corners in order); 0 where they overlap.

    Disjoint convex polygons are closest at a vertex of one of them, so the gap is the smallest
    vertex-to-rectangle distance, each computed in the other rectangle's own frame; the same local
    coordinates give the separating-axis overlap test on the four edge normals.
    """
    n = a.shape[0]
    if n == 0:
        return np.zeros(0)
    gap = np.full(n, np.inf)
    separated = np.zeros(n, dtype=bool)
    for box, pts in ((a, b), (b, a)):
        u, v, hl, hw = _frame_terms(box, pts)
        du = np.maximum(np.abs(u) - hl[:, None], 0.0)
        dv = np.maximum(np.abs(v) - hw[:, None], 0.0)
        gap = np.minimum(gap, np.sqrt(du * du + dv * dv).min(axis=1))
        separated |= ((u.min(1) > hl) | (u.max(1) < -hl) | (v.min(1) > hw) | (v.max(1) < -hw))
    return np.where(separated, gap, 0.0)


def candidate_pairs(cx: np.ndarray, cy: np.ndarray, reach_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs (i < j) whose centres are within ``reach_m`` (uniform grid, half neighbourhood)."""
    n = cx.shape[0]
    if n < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    gx = np.floor(cx / reach_m).astype(np.int64)
    gy = np.floor(cy / reach_m).astype(np.int64)
    gx -= gx.min()
    gy -= gy.min()
    stride = int(gy.max()) + 3
    key = gx * stride + (gy + 1)
    order = np.argsort(key, kind="stable")
    sorted_key = key[order]
    out_i, out_j = [], []
    for dx, dy in ((0, 0), (1, -1), (1, 0), (1, 1), (0, 1)):
        target = (gx + dx) * stride + (gy + 1 + dy)
        lo = np.searchsorted(sorted_key, target, side="left")
        hi = np.searchsorted(sorted_key, target, side="right")
        counts = hi - lo
        total = int(counts.sum())
        if total == 0:
            continue
        src = np.repeat(np.arange(n), counts)
        offs = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
        dst = order[np.repeat(lo, counts) + offs]
        if dx == 0 and dy == 0:
            keep = src < dst
            src, dst = src[keep], dst[keep]
        out_i.append(src)
        out_j.append(dst)
    if not out_i:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    i = np.concatenate(out_i)
    j = np.concatenate(out_j)
    close = np.hypot(cx[i] - cx[j], cy[i] - cy[j]) <= reach_m
    i, j = i[close], j[close]
    return np.minimum(i, j), np.maximum(i, j)


def pairwise_gaps(x, y, heading_rad, length_m, width_m, margin_m: float = _BROAD_MARGIN_M):
    """(i, j, gap_m) of every pair whose footprints may be within ``margin_m`` of each other."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    h = np.asarray(heading_rad, dtype=float)
    ln = np.asarray(length_m, dtype=float)
    wd = np.asarray(width_m, dtype=float)
    if x.shape[0] < 2:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, np.zeros(0)
    cx = x - np.cos(h) * ln / 2.0
    cy = y - np.sin(h) * ln / 2.0
    radius = float(np.max(np.hypot(ln, wd))) / 2.0
    i, j = candidate_pairs(cx, cy, 2.0 * radius + margin_m)
    corners = footprint_corners(x, y, h, ln, wd)
    return i, j, rectangle_gaps(corners[i], corners[j])


def points_in_polygon(px: np.ndarray, py: np.ndarray, polygon) -> np.ndarray:
    """Even-odd rule, vectorised over points; ``polygon`` is a sequence of (x, y)."""
    poly = np.asarray(polygon, dtype=float)
    inside = np.zeros(np.shape(px), dtype=bool)
    if poly.shape[0] < 3:
        return inside
    x1, y1 = poly[:, 0], poly[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    for a, b, c, d in zip(x1, y1, x2, y2, strict=True):
        if b == d:
            continue
        crosses = (b > py) != (d > py)
        x_at = a + (py - b) * (c - a) / (d - b)
        inside ^= crosses & (px < x_at)
    return inside


# --- results ----------------------------------------------------------------------------------

@dataclass(frozen=True)
class RunMetadata:
    controller: str
    layout: int
    density: str
    seed: int
    duration_s: float
    demand_scale: float = 1.0                  # ScenarioSpec.demand_scale
    demand_reading: str = "lanes-per-direction"   # ScenarioSpec.demand_scaling

    @classmethod
    def from_spec(cls, spec) -> RunMetadata:
        return cls(controller=spec.controller, layout=spec.layout, density=spec.density, seed=spec.seed,
                   duration_s=float(spec.duration_s), demand_scale=float(spec.demand_scale),
                   demand_reading=spec.demand_scaling)


@dataclass(frozen=True)
class TimeseriesRow:
    time_s: float
    active_vehicles: int
    mean_time_loss_s: float       # eq. 3 over the vehicles active now (their loss so far)
    mean_speed_mps: float         # eq. 4
    vehicles_arrived: int
    vehicles_waiting_to_enter: int


@dataclass(frozen=True)
class RunMetrics:
    controller: str
    layout: int
    density: str
    demand_scale: float
    demand_reading: str
    seed: int
    duration_s: float
    simulated_s: float
    vehicles_departed: int
    vehicles_arrived: int
    vehicles_active_at_end: int
    vehicles_waiting_to_enter: int
    mean_time_loss_s: float            # every departed vehicle (active ones: loss so far)
    mean_time_loss_arrived_s: float    # arrived vehicles only (SUMO tripinfo without unfinished)
    mean_depart_delay_s: float         # departed vehicles
    mean_depart_delay_incl_waiting_s: float   # plus the vehicles still waiting (delay so far)
    mean_total_delay_s: float          # depart delay + time loss, every vehicle due by now (see below)
    mean_speed_mps: float              # over all vehicle-steps (time average of eq. 4, weighted)
    stops_per_vehicle: float           # mean stop count over every vehicle that entered (see the module doc)
    never_stopped_share: float         # share (0..1) of every vehicle that entered with no stop
    stopped_vehicles: int              # vehicles that entered with at least one stop
    throughput_veh_per_h: float
    gap_violations: int
    gap_violations_in_junction: int    # of those, episodes starting inside the junction polygon
    min_gap_m: float                   # nan when no two vehicles were ever within 2 * radius + 3 m
    abrupt_decelerations: int
    max_decel_mps2: float              # largest executed deceleration seen (nan before two steps)
    sumo_emergency_braking_warnings: int
    sumo_collisions: int
    # the first MAX_EVENTS abrupt-deceleration episodes: (vehicle id, time s, deceleration m/s^2),
    # so a count above 0 can be traced to a vehicle and a moment (SUMO's log, a recorded bag)
    abrupt_deceleration_events: tuple[tuple[str, float, float], ...] = ()
    wall_time_s: float = math.nan      # filled by the caller
    real_time_factor: float = math.nan

    def with_wall_time(self, wall_time_s: float) -> RunMetrics:
        rtf = self.simulated_s / wall_time_s if wall_time_s > 0 else math.nan
        return replace(self, wall_time_s=wall_time_s, real_time_factor=rtf)

    def to_json_dict(self) -> dict[str, object]:
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in asdict(self).items()}


def _nanmean(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else math.nan


class MetricsCollector:
    """Feed it every step with ``update``; ``result()`` at any time."""

    def __init__(self, metadata, speed_limit_mps: float, step_length_s: float, *,
                 lane_speed_limits_mps: Mapping[str, float] | None = None,
                 planned_departures_s: Mapping[str, float] | None = None,
                 conflict_area_xy_m=(),
                 gap_threshold_m: float = GAP_THRESHOLD_M, abrupt_decel_mps2: float = ABRUPT_DECEL_MPS2,
                 timeseries_period_s: float = TIMESERIES_PERIOD_S) -> None:
        if not isinstance(metadata, RunMetadata):
            metadata = RunMetadata.from_spec(metadata)
        for name, value in (("speed_limit_mps", speed_limit_mps), ("step_length_s", step_length_s),
                            ("gap_threshold_m", gap_threshold_m), ("abrupt_decel_mps2", abrupt_decel_mps2),
                            ("timeseries_period_s", timeseries_period_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        self.metadata = metadata
        self.speed_limit_mps = float(speed_limit_mps)
        self.dt = float(step_length_s)
        self.lane_speed = dict(lane_speed_limits_mps or {})
        self.planned = dict(planned_departures_s or {})
        self.conflict_area = tuple(conflict_area_xy_m)
        self.gap_threshold_m = float(gap_threshold_m)
        self.abrupt_decel_mps2 = float(abrupt_decel_mps2)
        self._ts_every = max(1, round(timeseries_period_s / step_length_s))
        # per-vehicle accumulators in growable arrays, slot per vehicle id
        self._slot: dict[str, int] = {}
        cap = 1024
        self._time_loss = np.zeros(cap)
        self._prev_speed = np.full(cap, np.nan)
        self._prev_xy = np.full((cap, 2), np.nan)
        self._placed = np.zeros(cap, dtype=bool)
        self._prev_moved = np.full(cap, np.nan)
        self._abrupt = np.zeros(cap, dtype=bool)
        self._stops = np.zeros(cap, dtype=np.int64)
        self._moving = np.zeros(cap, dtype=bool)    # above STOP_RESUME_MPS since the last stop / entry
        self._arrived_flag = np.zeros(cap, dtype=bool)
        self._depart_delay: list[float] = []
        self._speed_sum = 0.0
        self._speed_count = 0
        self._departed = 0
        self._arrived = 0
        self._active = 0
        self._waiting = 0
        self._pending_ids: tuple[str, ...] = ()
        self._pending_known = True
        self._time_s = 0.0
        self._close_pairs: set[tuple[str, str]] = set()
        self.gap_violations = 0
        self.gap_violations_in_junction = 0
        self.min_gap_m = math.inf
        self.abrupt_decelerations = 0
        self.abrupt_events: list[tuple[str, float, float]] = []
        self.max_decel_mps2 = -math.inf
        self.sumo_emergency_braking = 0
        self.sumo_collisions = 0
        self._rows: list[TimeseriesRow] = []

    @classmethod
    def for_session(cls, session) -> MetricsCollector:
        """Collector for a started SumoSession: lane limits from its map, planned departures from
        its route file."""
        spec = session.files.spec
        return cls.for_scenario(session.files, session.intersection_map(), spec.speed_limit_mps,
                                spec.step_length_s)

    @classmethod
    def for_scenario(cls, files, imap: IntersectionMap, speed_limit_mps: float | None = None,
                     step_length_s: float | None = None) -> MetricsCollector:
        spec = files.spec
        return cls(RunMetadata.from_spec(spec), speed_limit_mps or spec.speed_limit_mps,
                   step_length_s or spec.step_length_s,
                   lane_speed_limits_mps={lane.lane_id: lane.speed_limit_mps for lane in imap.lanes},
                   planned_departures_s=files.planned_departures(),
                   conflict_area_xy_m=imap.conflict_area_xy_m)

    # --- feeding ------------------------------------------------------------------------------
    def _slots_for(self, ids: list[str]) -> np.ndarray:
        for vid in ids:
            if vid not in self._slot:
                self._slot[vid] = len(self._slot)
        n = len(self._slot)
        if n > self._time_loss.shape[0]:
            cap = max(n, 2 * self._time_loss.shape[0])
            self._time_loss = np.concatenate([self._time_loss, np.zeros(cap - self._time_loss.shape[0])])
            grow = cap - self._prev_speed.shape[0]
            self._prev_speed = np.concatenate([self._prev_speed, np.full(grow, np.nan)])
            self._prev_xy = np.concatenate([self._prev_xy, np.full((grow, 2), np.nan)])
            self._placed = np.concatenate([self._placed, np.zeros(grow, dtype=bool)])
            self._prev_moved = np.concatenate([self._prev_moved, np.full(grow, np.nan)])
            self._abrupt = np.concatenate([self._abrupt, np.zeros(grow, dtype=bool)])
            self._stops = np.concatenate([self._stops, np.zeros(grow, dtype=np.int64)])
            self._moving = np.concatenate([self._moving, np.zeros(grow, dtype=bool)])
            self._arrived_flag = np.concatenate([self._arrived_flag, np.zeros(grow, dtype=bool)])
        return np.fromiter((self._slot[v] for v in ids), dtype=np.int64, count=len(ids))

    def add_sumo_warnings(self, emergency_braking: int = 0, collisions: int = 0) -> None:
        self.sumo_emergency_braking += int(emergency_braking)
        self.sumo_collisions += int(collisions)

    def update(self, snapshot: StateSnapshot, departed_ids: Iterable[str] = (),
               arrived_ids: Iterable[str] = (), pending: int | Iterable[str] = 0,
               sumo_warnings=None) -> None:
        dt = self.dt
        self._time_s = snapshot.time_s
        insert_time = snapshot.time_s - dt
        just_departed = set(departed_ids)
        for vid in just_departed:
            self._departed += 1
            planned = self.planned.get(vid)
            if planned is not None:
                self._depart_delay.append(max(0.0, insert_time - planned))
        for vid in arrived_ids:
            self._arrived += 1
            slot = self._slot.get(vid)
            if slot is not None:
                self._arrived_flag[slot] = True
        if isinstance(pending, int):
            self._waiting = pending
            self._pending_ids = ()          # a bare count: the waiting vehicles' delays are unknown
            self._pending_known = pending == 0
        else:
            self._pending_ids = tuple(pending)
            self._waiting = len(self._pending_ids)
            self._pending_known = True
        if sumo_warnings is not None:
            self.add_sumo_warnings(sumo_warnings.emergency_braking, sumo_warnings.collisions)

        vehicles = snapshot.vehicles
        self._active = len(vehicles)
        if vehicles:
            ids = [v.id for v in vehicles]
            slots = self._slots_for(ids)
            speed = np.fromiter((v.speed_mps for v in vehicles), dtype=float, count=len(vehicles))
            vmax = np.fromiter((self.lane_speed.get(v.lane_id, self.speed_limit_mps) for v in vehicles),
                               dtype=float, count=len(vehicles))
            vmax = np.where(vmax > 0, vmax, self.speed_limit_mps)
            # SUMO inserts at the end of a step: no movement, so no time loss, in the insertion step
            moved = np.fromiter((v.id not in just_departed for v in vehicles), dtype=bool,
                                count=len(vehicles))
            self._time_loss[slots] += np.where(moved, dt * np.clip(1.0 - speed / vmax, 0.0, 1.0), 0.0)
            self._speed_sum += float(speed.sum())
            self._speed_count += len(vehicles)
            # abrupt decelerations from the executed motion, once per episode. SUMO's reported speed
            # is the motion of the vehicles SUMO drives; for a vehicle placed by moveToXY it is not:
            # it lags a hard stop (never falls faster than 9 m/s^2), is clamped to an internal
            # lane's speed on entering it (6.6 m/s on right turns) and is measured along the lane
            # shape on curved internal lanes. Once a vehicle's reported speed disagrees with its
            # displacement by more than the geometric noise of SUMO positions, it counts as placed
            # and its displacement is its speed from then on; a sideways jump of more than
            # LANE_CHANGE_JUMP_M in one step is SUMO's instantaneous lane change, for which only the
            # displacement along the heading is motion (in a tight turn the body axis and the front
            # bumper's direction of motion differ by up to L / R, so the along-heading part alone
            # would read a turn as braking)
            xy = np.array([(v.x_m, v.y_m) for v in vehicles], dtype=float)
            heading = np.fromiter((v.heading_rad for v in vehicles), dtype=float, count=len(vehicles))
            prev_xy = self._prev_xy[slots]
            dx, dy = xy[:, 0] - prev_xy[:, 0], xy[:, 1] - prev_xy[:, 1]
            along = dx * np.cos(heading) + dy * np.sin(heading)
            side = -dx * np.sin(heading) + dy * np.cos(heading)
            moved_mps = np.where(np.abs(side) > LANE_CHANGE_JUMP_M, along, np.hypot(dx, dy)) / dt
            differs = np.abs(np.nan_to_num(speed - moved_mps, nan=0.0)) > DISPLACEMENT_NOISE_MPS
            newly = differs & ~self._placed[slots]
            self._placed[slots] |= differs
            executed = np.where(self._placed[slots] & np.isfinite(moved_mps), moved_mps, speed)
            # the step a vehicle turns out placed compares displacement with displacement (its
            # reported speed before was not its motion either)
            decel = np.where(newly, self._prev_moved[slots] - moved_mps,
                             self._prev_speed[slots] - executed) / dt
            self._prev_moved[slots] = moved_mps
            # ">= threshold" up to float noise: SUMO brakes at exactly emergencyDecel and warns for it
            abrupt_now = np.nan_to_num(decel, nan=0.0) >= self.abrupt_decel_mps2 - 1e-6
            starts = abrupt_now & ~self._abrupt[slots]
            self.abrupt_decelerations += int(starts.sum())
            for k in np.flatnonzero(starts)[:max(0, MAX_EVENTS - len(self.abrupt_events))].tolist():
                self.abrupt_events.append((ids[k], round(snapshot.time_s, 6), round(float(decel[k]), 3)))
            if np.isfinite(decel).any():
                self.max_decel_mps2 = max(self.max_decel_mps2, float(np.nanmax(decel)))
            self._abrupt[slots] = abrupt_now
            # stops, with hysteresis: a fall below STOP_SPEED_MPS counts only after the vehicle was
            # above STOP_RESUME_MPS since its last stop (or since it entered)
            moving = self._moving[slots] | (executed > STOP_RESUME_MPS)
            stopped_now = moving & (executed < STOP_SPEED_MPS)
            self._stops[slots] += stopped_now
            self._moving[slots] = moving & ~stopped_now
            self._prev_speed[slots] = executed
            self._prev_xy[slots] = xy
            self._update_gaps(vehicles, ids)
        else:
            self._close_pairs = set()

        if snapshot.step % self._ts_every == 0:
            self._rows.append(self._row(snapshot))

    def _update_gaps(self, vehicles, ids: list[str]) -> None:
        n = len(vehicles)
        arr = np.array([(v.x_m, v.y_m, v.heading_rad, v.length_m, v.width_m) for v in vehicles], dtype=float)
        i, j, gaps = pairwise_gaps(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4])
        if n < 2 or gaps.size == 0:
            self._close_pairs = set()
            return
        self.min_gap_m = min(self.min_gap_m, float(gaps.min()))
        close = gaps < self.gap_threshold_m
        now = set()
        new_i, new_j = [], []
        for a, b in zip(i[close].tolist(), j[close].tolist(), strict=True):
            ia, ib = ids[a], ids[b]
            key = (ia, ib) if ia < ib else (ib, ia)
            now.add(key)
            if key not in self._close_pairs:
                new_i.append(a)
                new_j.append(b)
        self.gap_violations += len(new_i)
        if new_i and self.conflict_area:
            mx = (arr[new_i, 0] + arr[new_j, 0]) / 2.0
            my = (arr[new_i, 1] + arr[new_j, 1]) / 2.0
            self.gap_violations_in_junction += int(points_in_polygon(mx, my, self.conflict_area).sum())
        self._close_pairs = now

    def _row(self, snapshot: StateSnapshot) -> TimeseriesRow:
        if snapshot.vehicles:
            slots = np.fromiter((self._slot[v.id] for v in snapshot.vehicles), dtype=np.int64)
            loss = float(self._time_loss[slots].mean())
            speed = float(np.mean([v.speed_mps for v in snapshot.vehicles]))
        else:
            loss = speed = math.nan
        return TimeseriesRow(time_s=round(snapshot.time_s, 6), active_vehicles=len(snapshot.vehicles),
                             mean_time_loss_s=loss, mean_speed_mps=speed, vehicles_arrived=self._arrived,
                             vehicles_waiting_to_enter=self._waiting)

    # --- results ------------------------------------------------------------------------------
    def time_loss_of(self, vehicle_id: str) -> float:
        return float(self._time_loss[self._slot[vehicle_id]])

    def stops_of(self, vehicle_id: str) -> int:
        return int(self._stops[self._slot[vehicle_id]])

    def timeseries_rows(self) -> list[TimeseriesRow]:
        return list(self._rows)

    def result(self) -> RunMetrics:
        n = len(self._slot)
        loss = self._time_loss[:n]
        arrived = self._arrived_flag[:n]
        stops = self._stops[:n]
        m = self.metadata
        simulated = self._time_s
        waiting_delays = [max(0.0, simulated - self.planned[p])
                          for p in self._pending_ids if p in self.planned]
        depart_delays = np.asarray(self._depart_delay + waiting_delays)
        # Delays of the vehicles still waiting are known only when the caller passed their ids; with
        # a bare nonzero count (or no planned departures, as from a bag) both figures are NaN, never
        # silently the departed vehicles' figure.
        known = self._pending_known and bool(self.planned)
        # Total delay: every vehicle whose planned departure has passed, departed or still waiting,
        # with its depart delay plus its time loss so far (0 for a waiting one). Time loss alone
        # rewards a controller that keeps vehicles out of the network; this figure does not.
        due = len(self._depart_delay) + len(waiting_delays)
        total = (float(loss.sum()) + float(depart_delays.sum())) / due if known and due else math.nan
        return RunMetrics(
            controller=m.controller, layout=m.layout, density=m.density, demand_scale=m.demand_scale,
            demand_reading=m.demand_reading, seed=m.seed, duration_s=m.duration_s, simulated_s=simulated,
            vehicles_departed=self._departed, vehicles_arrived=self._arrived,
            vehicles_active_at_end=self._active, vehicles_waiting_to_enter=self._waiting,
            mean_time_loss_s=_nanmean(loss), mean_time_loss_arrived_s=_nanmean(loss[arrived]),
            mean_depart_delay_s=_nanmean(np.asarray(self._depart_delay)),
            mean_depart_delay_incl_waiting_s=_nanmean(depart_delays) if known else math.nan,
            mean_total_delay_s=total,
            mean_speed_mps=self._speed_sum / self._speed_count if self._speed_count else math.nan,
            stops_per_vehicle=_nanmean(stops),
            never_stopped_share=_nanmean(stops == 0),
            stopped_vehicles=int((stops > 0).sum()),
            throughput_veh_per_h=self._arrived * 3600.0 / simulated if simulated > 0 else math.nan,
            gap_violations=self.gap_violations,
            gap_violations_in_junction=self.gap_violations_in_junction,
            min_gap_m=self.min_gap_m if math.isfinite(self.min_gap_m) else math.nan,
            abrupt_decelerations=self.abrupt_decelerations,
            abrupt_deceleration_events=tuple(self.abrupt_events),
            max_decel_mps2=self.max_decel_mps2 if math.isfinite(self.max_decel_mps2) else math.nan,
            sumo_emergency_braking_warnings=self.sumo_emergency_braking,
            sumo_collisions=self.sumo_collisions,
        )
