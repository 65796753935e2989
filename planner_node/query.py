"""One planning query: states -> path confirmation -> space-time windows booked on the conflict
zones -> window-conditioned diffusion samples -> CBS -> fallback walk -> verified Plan + report
(Algorithm 1 of the seed, lines "CBS-Diffusion-Plan" and the validity check).

``Planner`` keeps what lives between queries: the map index, the bookings, the verified
trajectories kept for the next query, plan ids and the fallback count. It never imports ROS;
``planner_node.node`` wraps it.

Nothing unverified leaves a query: every trajectory of the returned plan is either a diffusion
sample that is valid (finite, inside the map, near its path, within speed and acceleration bounds)
and clear of everything with higher priority, or a yielding fallback profile; the whole set is then
re-verified pairwise (``QueryReport.verified_conflicts`` is the count that remains: 0 unless a
vehicle could not be protected even by its hardest stop, which is reported as unresolved).
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dsip_ros import types as t
from planner_node import cbs as cbs_mod
from planner_node import fallback as fb
from planner_node import kernels, walk_kernel
from planner_node.config import PlannerConfig
from planner_node.confirmation import (
    Confirmation,
    Exclusion,
    MapIndex,
    VehicleTask,
    confirm,
    lane_leaders,
    project,
)
from planner_node.conflicts import Bodies, body_disks, detect_conflicts, trajectory_headings
from planner_node.handover import SUMO_DECEL_MPS2
from planner_node.lead import predict_at_start
from planner_node.reservation import ZoneTable
from planner_node.windows import conditioning as cond
from planner_node.windows.booking import Approach, SlotBook, SlotView

PUBLISHED_HISTORY = 6          # lead_steps: the published plans kept (a lead of up to 5 planning periods)


def build_profile_sampler(config: PlannerConfig):
    """The window-conditioned profile sampler of the shipped (or configured) checkpoint."""
    from planner_node.profile.checkpoint import load_default_profile_prior, load_profile_prior
    from planner_node.profile.sampler import ProfileSampler, ProfileSamplerConfig

    prior = (load_profile_prior(config.profile_checkpoint) if config.profile_checkpoint
             else load_default_profile_prior())
    return ProfileSampler(prior, ProfileSamplerConfig(num_steps=config.denoise_steps, seed=config.seed,
                                                      threads=config.torch_threads))


class PlannerError(RuntimeError):
    """A query that could not be planned at all (no map yet, broken low-level planner)."""


@dataclass(frozen=True)
class QueryReport:
    plan_id: int
    step: int
    latency_ms: float
    vehicles_active: int
    vehicles_planned: int
    excluded: tuple[Exclusion, ...]
    conflicts_found: int
    conflicts_resolved: int
    cbs_nodes_expanded: int
    low_level_calls: int
    fallback_ids: tuple[str, ...]
    fallbacks_total: int
    budget_exceeded: bool
    verified_conflicts: int
    unresolved_ids: tuple[str, ...] = field(default_factory=tuple)
    follow_fallbacks: int = 0       # of the fallbacks: car-following profiles (the rest: the stop ladder)
    holding: int = 0                # vehicles told to hold at their stop line (booked beyond the horizon)
    window_booked: int = 0          # windows: vehicles holding a booking
    window_rebooked: int = 0        # windows: bookings (re)made by this query
    window_kept: int = 0            # windows: bookings kept as they were
    window_stopping: int = 0        # windows: booked profiles that stop at the line
    kept_trajectories: int = 0      # windows: verified trajectories kept from the last query (shifted)
    sampled_trajectories: int = 0   # windows: vehicles whose trajectory was (re)sampled by this query
    raw_valid_samples: int = 0      # windows: of the sampled, raw samples within the kinematic bounds
    window_misses: int = 0          # windows: trajectories entering or leaving a zone outside its window
    stage_ms: tuple[tuple[str, float], ...] = field(default_factory=tuple)
    release_holds: int = 0          # vehicles planned on past the release point: SUMO would brake them hard
    close_releases: int = 0         # vehicles released at the last point although SUMO will brake them hard
    lead_on_plan: int = 0           # lead_steps: vehicles planned from their last trajectory's point ...
    lead_straight: int = 0          # ... and from a straight-on prediction (not on a trajectory)
    # the query's CPU time in its thread (``Planner.cpu_clock``); well below ``latency_ms`` when the
    # planner waited for a CPU (other processes, or a virtual machine's host, had it)
    cpu_ms: float = math.nan

    @property
    def fallbacks(self) -> int:
        return len(self.fallback_ids)


@dataclass(frozen=True)
class QueryOutcome:
    plan: t.Plan
    report: QueryReport


def _cv_prediction(state: t.VehicleState, n_points: int, dt_s: float, decel_mps2: float = 0.0) -> np.ndarray:
    """Straight along the heading at the current speed (braking at ``decel_mps2`` to a stop)."""
    v = max(state.speed_mps if np.isfinite(state.speed_mps) else 0.0, 0.0)
    h = state.heading_rad if np.isfinite(state.heading_rad) else 0.0
    tt = np.arange(n_points) * dt_s
    if decel_mps2 > 0:
        tt = np.minimum(tt, v / decel_mps2)
    k = v * tt - 0.5 * decel_mps2 * tt * tt
    return np.stack([state.x_m + k * np.cos(h), state.y_m + k * np.sin(h)], axis=-1)


class Planner:
    """Stateful planning across queries; ``plan(snapshot)`` is one query."""

    def __init__(self, config: PlannerConfig, clock: Callable[[], float] = time.perf_counter,
                 cpu_clock: Callable[[], float] = time.thread_time, profile_sampler=None) -> None:
        self.config = config
        # the window-conditioned profile sampler (planner_node.profile); the shipped one by default
        self.profile_sampler = build_profile_sampler(config) if profile_sampler is None else profile_sampler
        self._retry_sampler = None
        # id -> (start time, (T, 2) points, age in queries, (T,) progress along its path)
        self._kept: dict[str, tuple[float, np.ndarray, int, np.ndarray]] = {}
        self._drawn: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        self.clock = clock
        self.cpu_clock = cpu_clock      # the query runs in the calling thread (torch with one thread too)
        self._cpu_start = 0.0           # cpu_clock() when the current query started
        self.index: MapIndex | None = None
        self._lane_limits: dict[str, float] = {}
        # lead_steps: the vehicles in the states that some published plan had (the others SUMO has
        # driven since they entered: planner_node/lead.py predicts them as SUMO drives)
        self._ever_planned: frozenset[str] = frozenset()
        # the last plans, oldest first: (start time, trajectories by id), what the executors follow
        self._published: collections.deque[tuple[float, dict[str, t.Trajectory]]] = collections.deque(
            maxlen=PUBLISHED_HISTORY)
        self._next_plan_id = 1
        self._released: frozenset[str] = frozenset()     # vehicles released to SUMO by earlier queries
        self.fallbacks_total = 0
        self.queries = 0
        self._footprint = config.footprint()
        self._profiles = config.fallback_profiles()
        self._follow = config.follow_limits() if config.follow_fallback else None
        self._last_positions: tuple[int, dict[str, tuple[float, float]]] | None = None
        self._table: ZoneTable | None = None
        self._slots: SlotBook | None = None
        walk_kernel.warm_up()   # compile (or load) the walk's kernels now, not in the first query

    def note_positions(self, step: int, positions: dict[str, tuple[float, float]]) -> None:
        """Positions of every vehicle at ``step`` (call it for EVERY states message).

        The next query at ``step + 1`` takes each vehicle's speed from its displacement over that
        step (eq. 23: what the executor really did) instead of the reported speed: SUMO clamps the
        speed it reports for a vehicle moved by moveToXY to the lane's speed (e.g. 6.6 m/s on a
        turn lane), which would make the plan start with a jump.
        """
        self._last_positions = (step, positions)

    def _displacement_speeds(self, snapshot: t.StateSnapshot) -> t.StateSnapshot:
        if self._last_positions is None or self._last_positions[0] != snapshot.step - 1:
            return snapshot
        prev = self._last_positions[1]
        dt = snapshot.step_length_s
        out = []
        for v in snapshot.vehicles:
            p = prev.get(v.id)
            if p is not None and dt > 0 and np.isfinite(v.x_m) and np.isfinite(v.y_m):
                sp = float(np.hypot(v.x_m - p[0], v.y_m - p[1]) / dt)
                if np.isfinite(sp) and sp <= 30.0:
                    v = dataclasses.replace(v, speed_mps=sp)
            out.append(v)
        return dataclasses.replace(snapshot, vehicles=tuple(out))

    def set_map(self, imap: t.IntersectionMap) -> None:
        self.index = MapIndex(imap)
        # each lane's limit: where lead_steps predicts a vehicle SUMO drives freely (planner_node/lead.py)
        self._lane_limits = {lid: float(ln.speed_limit_mps) for lid, ln in self.index.lanes.items()}
        table = ZoneTable(self.index, self.config.zone_settings())
        self._table = table
        exit_u = np.array([m.exit_u_m for m in table.movements])
        self._slots = SlotBook(table.zone_in, table.zone_out, table.stop_u_m, table.clear_u_m,
                               table.cruise_mps, exit_u, self.config.window_settings())
        self._kept = {}

    def _valid(self, xy: np.ndarray, tasks: list[VehicleTask], index: MapIndex) -> np.ndarray:
        cfg = self.config
        min_x, min_y, max_x, max_y = index.bounds
        m = cfg.map_margin_m
        finite = np.isfinite(xy).all(axis=(1, 2))
        safe = np.where(np.isfinite(xy), xy, 0.0)
        inside = ((safe[..., 0] >= min_x - m) & (safe[..., 0] <= max_x + m)
                  & (safe[..., 1] >= min_y - m) & (safe[..., 1] <= max_y + m)).all(axis=1)
        v = np.hypot(*np.diff(safe, axis=1).transpose(2, 0, 1)) / cfg.time_step_s          # (n, T-1)
        v_lim = np.array([task.speed_limit_mps for task in tasks])
        v0 = np.array([max(task.state.speed_mps, 0.0) for task in tasks])
        v_full = np.concatenate([v0[:, None], v], axis=1)
        speed_ok = (v <= v_lim[:, None] + cfg.max_speed_margin_mps).all(axis=1)
        # per step: strictly below the 9 m/s^2 an abrupt deceleration is counted at (the metric works
        # on per-step displacements); over 0.3 s windows: the configured bound (a few cm of sample
        # jitter per point would otherwise read as large per-step accelerations)
        step_ok = (np.abs(np.diff(v_full, axis=1)) / cfg.time_step_s <= cfg.max_step_accel_mps2).all(axis=1)
        win = 3
        window_ok = (np.abs(v_full[:, win:] - v_full[:, :-win]) / (win * cfg.time_step_s)
                     <= cfg.max_accel_mps2).all(axis=1)
        accel_ok = step_ok & window_ok
        # near its reference path: distance of every point to the nearest path point
        paths = kernels.f64(np.stack([task.path_xy_m for task in tasks]))                  # (n, P, 2)
        lane_ok = (kernels.nearest_vertex_distance(safe, paths) <= cfg.max_lane_deviation_m).all(axis=1)
        return finite & inside & speed_ok & accel_ok & lane_ok

    def _approaches(self, tasks: list[VehicleTask], leader: np.ndarray) -> list[Approach]:
        table = self._table
        out = []
        for b, task in enumerate(tasks):
            k = table.movement_for(task.lanes)
            xy = np.array([task.state.x_m, task.state.y_m])
            u = -task.along_m if k is None else table.movements[k].progress_m(xy)
            lead = int(leader[b])
            out.append(Approach(task.state.id, -1 if k is None else k, float(u),
                                max(task.state.speed_mps, 0.0),
                                task.speed_limit_mps, task.state.lane_id, lead,
                                tasks[lead].state.length_m if lead >= 0 else 5.0))
        return out

    def plan(self, snapshot: t.StateSnapshot) -> QueryOutcome:
        """One query with space-time windows (``planner_node.windows``): every vehicle's crossing is
        booked upstream; its trajectory follows the booked profile; the walk makes the set safe."""
        if self.index is None:
            raise PlannerError("no intersection map received yet: the planner needs /dsip/map first")
        cfg = self.config
        t_start = self.clock()
        self._cpu_start = self.cpu_clock()
        stages: list[tuple[str, float]] = []
        snapshot = self._displacement_speeds(snapshot)
        lead = predict_at_start(snapshot, self._published, cfg.lead_steps, cfg.time_step_s,
                                lane_limits_mps=self._lane_limits,
                                never_planned=frozenset(st.id for st in snapshot.vehicles
                                                        if st.id not in self._ever_planned)
                                if cfg.lead_steps else frozenset())
        ahead = {st.id: st for st in lead.snapshot.vehicles} if cfg.lead_steps else None
        confirmed = confirm(snapshot, self.index, cfg.confirmation(), released_before=self._released,
                            planned_from=ahead)
        snapshot = lead.snapshot
        lead_counts = {"lead_on_plan": len(lead.on_plan), "lead_straight": len(lead.straight)}
        self._released = frozenset(s.id for s in confirmed.released)
        tasks, excluded = confirmed.tasks, confirmed.excluded
        n, n_pts, dt = len(tasks), cfg.horizon_points, cfg.time_step_s
        unplanned = [e.state for e in excluded if e.state is not None] + confirmed.released
        if ahead is not None:
            unplanned = [ahead.get(s.id, s) for s in unplanned]
        obstacles = self._obstacles(unplanned, braking=confirmed.released_braking)
        stages.append(("confirm", (self.clock() - t_start) * 1e3))
        plan_id = self._next_plan_id
        self._next_plan_id += 1
        self.queries += 1
        if n == 0:
            self._slots.update(snapshot.time_s, [])
            return self._outcome(snapshot, plan_id, [], np.zeros((0, n_pts, 2)), np.zeros(0, int),
                                 excluded, 0, 0, 0, 0, False, 0, np.zeros(0, bool), stages, t_start,
                                 handover=confirmed, **lead_counts)
        t0 = self.clock()
        leader = lane_leaders(tasks)
        approaches = self._approaches(tasks, leader)
        view = self._slots.update(snapshot.time_s, approaches)
        self._slots_now = snapshot.time_s
        stages.append(("windows", (self.clock() - t0) * 1e3))
        t0 = self.clock()
        table = self._table
        conds = [self._conditioning(a, view, b) for b, a in enumerate(approaches)]
        self._drawn = {}        # row -> [(xy, s)] of every trajectory this query drew for it
        cand, keep = self._kept_trajectories(tasks, view, snapshot.time_s)
        fresh = np.nonzero(~keep)[0]
        paths = [task.path_xy_m for task in tasks]
        if fresh.size:
            cand[fresh] = self._sample_profiles(fresh, tasks, conds, [()] * len(fresh))
        resampled = set(int(b) for b in fresh)
        # a kept trajectory whose extension misses its window, or a sample outside the bounds or its
        # window, is drawn again with several samples per vehicle (the best valid one is taken)
        in_window = self._in_windows(self._occupancy(self._progress(cand), approaches, view), approaches)
        bad = np.nonzero(~(self._raw_ok(self._progress(cand), tasks) & in_window))[0]
        if bad.size and cfg.retry_samples > 1:
            cand[bad] = self._sample_profiles(bad, tasks, conds, [()] * len(bad), retry=True)
            resampled.update(int(b) for b in bad)
        stages.append(("sample", (self.clock() - t0) * 1e3))
        heading0 = np.array([task.state.heading_rad for task in tasks])
        length = np.array([task.state.length_m for task in tasks])
        width = np.array([task.state.width_m for task in tasks])
        key = view.order_key_s.copy()
        for _ in range(2):      # lane order: a follower never before its leader
            for b in np.argsort([task.along_m for task in tasks], kind="stable"):
                lead = leader[b]
                if lead >= 0 and key[b] <= key[lead]:
                    key[b] = key[lead] + 1e-3
        t0 = self.clock()
        found = expanded = 0
        calls = 1 if fresh.size else 0
        footprint = self._footprint
        if cfg.use_cbs:
            def detect(xy: np.ndarray):
                heads = trajectory_headings(xy, heading0, length)
                return detect_conflicts(body_disks(xy, heads, length, width, footprint.disks_per_vehicle),
                                        footprint)

            def centers(xy: np.ndarray) -> np.ndarray:
                h = trajectory_headings(xy, heading0, length)
                return xy - np.stack([np.cos(h), np.sin(h)], axis=-1) * (length / 2)[:, None, None]

            def sample(sel: np.ndarray, disks: list[np.ndarray], warm_rows: np.ndarray,
                       it: int) -> np.ndarray:
                sel = np.asarray(sel, dtype=int)
                resampled.update(int(b) for b in sel)
                boxes = [cond.boxes_from_disks(paths[b], d, dt) for b, d in zip(sel, disks, strict=True)]
                return self._sample_profiles(sel, tasks, conds, boxes, retry=True)

            half_diag = np.hypot(length / 2, width / 2)
            rho = half_diag[None, :] + footprint.gap_m + width[:, None] / 2
            result = cbs_mod.search(cand, key, sample, detect, centers, rho, cfg.cbs(), clock=self.clock)
            cand, best_conflicts = result.best.xy, result.best.conflicts
            found, expanded, calls = result.root_conflicts, result.expansions, calls + result.low_level_calls
        else:
            best_conflicts = None
        stages.append(("cbs", (self.clock() - t0) * 1e3))
        t0 = self.clock()
        cand_s = self._progress(cand)
        raw_ok = self._raw_ok(cand_s, tasks)
        in_window = self._in_windows(self._occupancy(cand_s, approaches, view), approaches)
        ok = raw_ok & in_window & self._valid(cand, tasks, self.index)
        hold = np.full(n, np.inf)
        for b, a in enumerate(approaches):
            if view.booked[b] and view.first_in_s[b] > cfg.horizon_s:
                hold[b] = max(table.stop_u_m[a.movement] - a.u_m, -fb.HOLD_TOLERANCE_M)
        order = np.lexsort((np.arange(n), key))
        res = fb.resolve(cand, ok, [task.path_xy_m for task in tasks],
                         np.array([task.state.speed_mps for task in tasks]),
                         np.array([task.speed_limit_mps for task in tasks]), heading0, length, width,
                         order, self._footprint, dt, self._profiles, obstacles=obstacles,
                         max_total_promotions=cfg.max_total_promotions(n),
                         ref_paths=[task.path_xy_m for task in tasks], follow=self._follow,
                         slow_obstacle_mps=math.inf if cfg.protect_uncommitted else cfg.slow_obstacle_mps,
                         hold_m=hold,
                         leader=leader if cfg.leader_stop_check else None,
                         replan_steps=cfg.plan_every_steps, candidate_conflicts=best_conflicts)
        verified = fb.verify(res.xy, heading0, length, width, self._footprint, obstacles=obstacles)
        stages.append(("fallback_verify", (self.clock() - t0) * 1e3))
        is_sample = np.asarray(res.source) == fb.SOURCE_SAMPLE
        is_sample &= (np.abs(res.xy - cand) < 1e-9).all(axis=(1, 2))   # a sample is taken as it is
        res_s = np.where(is_sample[:, None], cand_s, cond.progress_of(res.xy)) if n else cand_s
        for a, occ in zip(approaches, self._occupancy(res_s, approaches, view), strict=True):
            if occ:
                self._slots.commit_occupancy(a.vehicle_id, occ)
        sampled = np.zeros(n, dtype=bool)
        sampled[list(resampled)] = True
        ages = {vid: kept[2] for vid, kept in self._kept.items()}
        self._kept = {task.state.id: (snapshot.time_s, res.xy[b].copy(),
                                      0 if sampled[b] else ages.get(task.state.id, 0) + 1, res_s[b].copy())
                      for b, task in enumerate(tasks) if is_sample[b]}
        outcome = self._outcome(snapshot, plan_id, tasks, res.xy, res.source, excluded, found,
                                max(0, found - verified), expanded, calls, False, verified, res.unresolved,
                                stages, t_start, handover=confirmed, slots=view, hold=hold,
                                windows_counts={"kept_trajectories": int(np.count_nonzero(~sampled)),
                                                "sampled_trajectories": int(np.count_nonzero(sampled)),
                                                "raw_valid_samples": int(np.count_nonzero(raw_ok & sampled)),
                                                "window_misses": int(np.count_nonzero(~in_window))},
                                **lead_counts)
        return outcome

    # --- windows: conditioning, samples, kept trajectories ----------------------------------------
    def _conditioning(self, a: Approach, view: SlotView, b: int) -> cond.Conditioning:
        table, cfg = self._table, self.config
        k = a.movement
        curve, v_curve = None, a.v_limit_mps
        if k >= 0 and table.cruise_mps[k] < a.v_limit_mps - 0.1:
            curve, v_curve = (0.0, float(table.movements[k].exit_u_m)), float(table.cruise_mps[k])
        arrival = float(view.order_key_s[b]) if view.booked[b] else math.inf
        return cond.conditioning(view.profiles[b], arrival, cfg.horizon_s, a.u_m, curve, v_curve)

    def _sample_profiles(self, rows: np.ndarray, tasks: list[VehicleTask], conds: list[cond.Conditioning],
                         boxes: list[tuple], retry: bool = False) -> np.ndarray:
        """(m, T, 2): one window-conditioned diffusion sample per row, placed on its path (with
        ``retry``, the best of ``retry_samples`` samples)."""
        from planner_node.profile.sampler import ProfileQuery

        queries = []
        for b, bx in zip(rows, boxes, strict=True):
            task, c = tasks[int(b)], conds[int(b)]
            a0 = self._accel_now(task)
            queries.append(ProfileQuery(max(task.state.speed_mps, 0.0), a0, (c.t_w_s, c.s_w_m, c.v_w_mps),
                                        task.speed_limit_mps, c.curve, bx))
        sampler = self.profile_sampler
        if retry:
            if self._retry_sampler is None:
                self._retry_sampler = sampler.with_samples_per_query(self.config.retry_samples)
            sampler = self._retry_sampler
        out = sampler.sample(queries)
        s = np.maximum.accumulate(np.maximum(out.best_s_m, 0.0), axis=1)
        xy = fb.points_along_each([tasks[int(b)].path_xy_m for b in rows], s)
        for r, b in enumerate(rows):
            self._drawn.setdefault(int(b), []).append((xy[r], s[r]))
        return xy

    def _progress(self, xy: np.ndarray) -> np.ndarray:
        """(n, T) progress along the path of each row's trajectory: the drawn (or kept) profile it
        was placed from, so that its kinematics are the sample's own, not the chords between the
        placed points."""
        s = cond.progress_of(xy)
        for b, drawn in self._drawn.items():
            for pts, prog in drawn:
                if np.array_equal(pts, xy[b]):
                    s[b] = prog
                    break
        return s

    def _accel_now(self, task: VehicleTask) -> float:
        """The acceleration the vehicle's last trajectory had at this time (0 without one), so that a
        new sample starts where the executed motion is (no jump in acceleration)."""
        kept = self._kept.get(task.state.id)
        if kept is None:
            return 0.0
        start, _, _, s = kept
        v = np.diff(s) / self.config.time_step_s
        k = max(1, min(len(v) - 1, round((self._slots_now - start) / self.config.time_step_s)))
        return float(np.clip((v[k] - v[k - 1]) / self.config.time_step_s, -4.5, 2.5))

    def _kept_trajectories(self, tasks: list[VehicleTask], view: SlotView,
                           now_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Incremental re-planning: (n, T, 2) trajectories and (n,) bool kept. A vehicle whose
        booking did not change keeps its last verified diffusion trajectory, shifted by the time
        since and extended at its end at its last speed, while it is on it and for at most
        ``keep_max_queries`` queries in a row (the extension stays a short tail); the rest are
        sampled anew."""
        cfg = self.config
        n, n_pts, dt = len(tasks), cfg.horizon_points, cfg.time_step_s
        out = np.zeros((n, n_pts, 2))
        keep = np.zeros(n, dtype=bool)
        for b, task in enumerate(tasks):
            prev = self._kept.get(task.state.id)
            if prev is None or view.changed[b] or prev[2] >= cfg.keep_max_queries:
                continue
            start, xy, _, s_prev = prev
            k = round((now_s - start) / dt)
            if not 0 < k < n_pts - 2:
                continue
            if np.hypot(xy[k, 0] - task.state.x_m, xy[k, 1] - task.state.y_m) > cfg.keep_tolerance_m:
                continue
            part = xy[k:]
            s = s_prev[k:] - s_prev[k]
            v_end = (s[-1] - s[-2]) / dt
            a_end = (s[-1] - 2 * s[-2] + s[-3]) / (dt * dt)
            # the tail goes on at the trajectory's last acceleration (no jump in acceleration),
            # within 0 and the speed limit
            v_ext = np.clip(v_end + a_end * dt * np.arange(1, k + 1), 0.0, task.speed_limit_mps)
            end_m = project(task.path_xy_m, part[-1])[0]      # where the kept part ends on the path
            tail = fb.points_along(task.path_xy_m, end_m + np.cumsum(v_ext) * dt)
            out[b] = np.concatenate([part, tail])[:n_pts]
            self._drawn.setdefault(b, []).append((out[b], np.concatenate([s, s[-1] + np.cumsum(v_ext) * dt])))
            keep[b] = True
        return out, keep

    def _raw_ok(self, s: np.ndarray, tasks: list[VehicleTask]) -> np.ndarray:
        """(n,) bool: each trajectory's progress ``s`` (n, T) is within the kinematic bounds of a raw
        sample (``planner_node.profile.representation.SAMPLE_BOUNDS``), from its start speed on."""
        from planner_node.profile.representation import SAMPLE_BOUNDS

        dt = self.config.time_step_s
        v0 = np.array([max(task.state.speed_mps, 0.0) for task in tasks])
        v = np.concatenate([v0[:, None], np.diff(s, axis=1) / dt], axis=1)
        a = np.diff(v, axis=1) / dt
        j = np.diff(a[:, 1:], axis=1) / dt
        v_lim = np.array([task.speed_limit_mps for task in tasks])
        b = SAMPLE_BOUNDS
        return (np.isfinite(s).all(axis=1) & (v >= -1e-6).all(axis=1)
                & (v <= v_lim[:, None] + b.v_tol_mps).all(axis=1)
                & (a[:, 1:] >= b.a_min_mps2).all(axis=1) & (a[:, 1:] <= b.a_max_mps2).all(axis=1)
                & (np.abs(j) <= b.jerk_max_mps3).all(axis=1))

    def _occupancy(self, s: np.ndarray, approaches: list[Approach],
                   view: SlotView) -> list[dict[int, tuple[float, float]] | None]:
        """Each booked vehicle's zone occupancy along its trajectory (other movement -> absolute
        (t_in, t_out)); zones it has left are not in it, nor zones it does not reach in the horizon;
        a zone it is still inside at the horizon's end lasts at least until then."""
        table, cfg = self._table, self.config
        now, horizon = self._slots_now, cfg.horizon_s
        out: list[dict[int, tuple[float, float]] | None] = []
        for b, a in enumerate(approaches):
            booking = self._slots.bookings.get(a.vehicle_id) if view.booked[b] else None
            if booking is None or not booking.windows:
                out.append(None)
                continue
            js = np.fromiter(booking.windows, dtype=int)
            zin = table.zone_in[a.movement, js] - a.u_m
            zout = table.zone_out[a.movement, js] - a.u_m
            t = cond.first_time_at(s[b:b + 1].repeat(2, axis=0), np.stack([zin, zout]), cfg.time_step_s)
            occ = {}
            for z, j in enumerate(js):
                if zout[z] <= 0 or not np.isfinite(t[0, z]):
                    continue
                t_in = booking.windows[int(j)][0] if zin[z] <= 0 else now + t[0, z]
                t_out = (now + t[1, z] if np.isfinite(t[1, z])
                         else max(booking.windows[int(j)][1], now + horizon))
                occ[int(j)] = (float(t_in), float(t_out))
            out.append(occ)
        return out

    def _in_windows(self, occupancy: list[dict[int, tuple[float, float]] | None],
                    approaches: list[Approach]) -> np.ndarray:
        """(n,) bool: no trajectory occupies a zone inside another vehicle's window there (with half
        the booking margin: the walk checks the exact footprints)."""
        margin = self.config.window_margin_s / 2
        return np.array([occ is None or self._slots.occupancy_clear(a.vehicle_id, occ, margin)
                         for occ, a in zip(occupancy, approaches, strict=True)], dtype=bool)

    def _obstacles(self, candidates: list[t.VehicleState],
                   braking: frozenset[str] = frozenset()) -> Bodies | None:
        states = [s for s in candidates if np.isfinite(s.x_m) and np.isfinite(s.y_m)]
        if not states:
            return None
        cfg = self.config
        xy = np.stack([_cv_prediction(s, cfg.horizon_points, cfg.time_step_s,
                                      SUMO_DECEL_MPS2 if s.id in braking else 0.0) for s in states])
        heading = np.array([s.heading_rad if np.isfinite(s.heading_rad) else 0.0 for s in states])
        length = np.array([s.length_m if np.isfinite(s.length_m) and s.length_m > 0 else 5.0 for s in states])
        width = np.array([s.width_m if np.isfinite(s.width_m) and s.width_m > 0 else 1.8 for s in states])
        return body_disks(xy, np.repeat(heading[:, None], cfg.horizon_points, axis=1), length, width,
                          cfg.disks_per_vehicle)

    def _outcome(self, snapshot: t.StateSnapshot, plan_id: int, tasks: list[VehicleTask], xy: np.ndarray,
                 source: np.ndarray, excluded: list[Exclusion], found: int, resolved: int, expanded: int,
                 calls: int, budget_exceeded: bool, verified: int, unresolved: np.ndarray,
                 stages: list[tuple[str, float]], t_start: float,
                 handover: Confirmation | None = None, lead_on_plan: int = 0,
                 lead_straight: int = 0, slots: SlotView | None = None,
                 hold: np.ndarray | None = None,
                 windows_counts: dict[str, int] | None = None) -> QueryOutcome:
        cfg = self.config
        trajs = []
        if tasks:
            heading0 = np.array([task.state.heading_rad for task in tasks])
            headings = trajectory_headings(xy, heading0, np.array([task.state.length_m for task in tasks]))
            speeds = np.concatenate(
                [np.array([[max(task.state.speed_mps, 0.0)] for task in tasks]),
                 np.hypot(*np.diff(xy, axis=1).transpose(2, 0, 1)) / cfg.time_step_s], axis=1)
        for b, task in enumerate(tasks):
            kind = int(source[b])
            src = t.SOURCE_DIFFUSION if kind == fb.SOURCE_SAMPLE else t.SOURCE_FALLBACK
            trajs.append(t.Trajectory(
                vehicle_id=task.state.id, plan_id=plan_id, start_time_s=snapshot.time_s,
                time_step_s=cfg.time_step_s, points_xy_m=xy[b],
                valid_until_s=snapshot.time_s + cfg.horizon_s, source=src,
                headings_rad=headings[b], speeds_mps=speeds[b],
            ))
        if cfg.lead_steps:      # only a planner that plans ahead predicts along its published plans
            self._published.append((snapshot.time_s, {tr.vehicle_id: tr for tr in trajs}))
            present = {st.id for st in snapshot.vehicles}
            self._ever_planned = (self._ever_planned | {tr.vehicle_id for tr in trajs}) & present
        fallback_ids = tuple(task.state.id for b, task in enumerate(tasks) if source[b] != fb.SOURCE_SAMPLE)
        follow_count = int(np.count_nonzero(np.asarray(source) == fb.SOURCE_FOLLOW))
        self.fallbacks_total += len(fallback_ids)
        latency_ms = (self.clock() - t_start) * 1e3
        cpu_ms = (self.cpu_clock() - self._cpu_start) * 1e3
        report = QueryReport(
            plan_id=plan_id, step=snapshot.step, latency_ms=latency_ms,
            vehicles_active=len(snapshot.vehicles), vehicles_planned=len(tasks), excluded=tuple(excluded),
            conflicts_found=found, conflicts_resolved=resolved, cbs_nodes_expanded=expanded,
            low_level_calls=calls, fallback_ids=fallback_ids, fallbacks_total=self.fallbacks_total,
            budget_exceeded=budget_exceeded, verified_conflicts=verified,
            unresolved_ids=tuple(task.state.id for b, task in enumerate(tasks) if unresolved[b]),
            follow_fallbacks=follow_count,
            holding=0 if hold is None else int(np.count_nonzero(np.isfinite(hold))),
            window_booked=0 if slots is None else int(np.count_nonzero(slots.booked)),
            window_rebooked=0 if slots is None else slots.rebooked_now,
            window_kept=0 if slots is None else slots.kept_now,
            window_stopping=0 if slots is None else int(np.count_nonzero(slots.stopping)),
            stage_ms=tuple(stages),
            release_holds=0 if handover is None else len(handover.held),
            close_releases=0 if handover is None else len(handover.close_releases),
            lead_on_plan=lead_on_plan, lead_straight=lead_straight, cpu_ms=cpu_ms,
            **(windows_counts or {}),
        )
        plan = t.Plan(plan_id=plan_id, step=snapshot.step, time_s=snapshot.time_s, trajectories=tuple(trajs))
        return QueryOutcome(plan=plan, report=report)
