"""One planning query: states -> path confirmation -> space-time windows booked on the conflict
zones -> window-conditioned diffusion samples -> CBS -> fallback walk -> verified Plan + report
(Algorithm 1 of the seed, lines "CBS-Diffusion-Plan" and the validity check).

This module only runs the stages in order; each is its own package: ``intake`` (the vehicles a
query plans, along what, from where), ``windows`` (the bookings), ``sampling`` (the samples and
the kept trajectories), ``coordination`` (CBS over the samples), ``safety`` (the walk and the
verification). ``Planner`` keeps what lives between queries: the map index, the bookings, the
verified trajectories kept for the next query, plan ids and the fallback count. It never imports
ROS; ``planner_node.node`` wraps it.

Nothing unverified leaves a query: every trajectory of the returned plan is either a diffusion
sample that is valid (finite, inside the map, near its path, within speed and acceleration bounds,
inside its windows) and clear of everything with higher priority, or a yielding fallback profile;
the whole set is then re-verified pairwise (``QueryReport.verified_conflicts`` is the count that
remains: 0 unless a vehicle could not be protected even by its hardest stop, which is reported as
unresolved).
"""

from __future__ import annotations

import collections
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from dsip_ros import types as t
from planner_node.config import PlannerConfig
from planner_node.coordination import cbs
from planner_node.coordination.conflicts import trajectory_headings
from planner_node.intake.confirmation import Confirmation, MapIndex, VehicleTask, confirm, lane_leaders
from planner_node.intake.lead import predict_at_start
from planner_node.intake.speeds import DisplacementSpeeds
from planner_node.report import QueryReport
from planner_node.safety import fallback as fb
from planner_node.safety import walk_kernel
from planner_node.safety.obstacles import obstacles as unplanned_obstacles
from planner_node.safety.validity import valid_trajectories
from planner_node.sampling.trajectories import Trajectories, build_profile_sampler
from planner_node.windows import approaches as ap
from planner_node.windows.booking import SlotBook, SlotView
from planner_node.windows.conditioning import boxes_from_disks, progress_of
from planner_node.windows.zones import ZoneTable

PUBLISHED_HISTORY = 6          # lead_steps: the published plans kept (a lead of up to 5 planning periods)


class PlannerError(RuntimeError):
    """A query that could not be planned at all (no map yet)."""


@dataclass(frozen=True)
class QueryOutcome:
    plan: t.Plan
    report: QueryReport


class Planner:
    """Stateful planning across queries; ``plan(snapshot)`` is one query. ``profile_sampler``:
    the sampler of the shipped (or configured) profile prior by default
    (``planner_node.sampling.trajectories.Trajectories`` says what another must offer)."""

    def __init__(self, config: PlannerConfig, clock: Callable[[], float] = time.perf_counter,
                 cpu_clock: Callable[[], float] = time.thread_time, profile_sampler=None) -> None:
        self.config = config
        self.profile_sampler = build_profile_sampler(config) if profile_sampler is None else profile_sampler
        self.trajectories = Trajectories(config, self.profile_sampler)
        self.clock = clock
        self.cpu_clock = cpu_clock      # the query runs in the calling thread (torch with one thread too)
        self._cpu_start = 0.0           # cpu_clock() when the current query started
        self.index: MapIndex | None = None
        self._lane_limits: dict[str, float] = {}
        self._speeds = DisplacementSpeeds()
        # lead_steps: the vehicles in the states that some published plan had (the others SUMO has
        # driven since they entered: planner_node/intake/lead.py predicts them as SUMO drives)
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
        self._table: ZoneTable | None = None
        self._slots: SlotBook | None = None
        walk_kernel.warm_up()   # compile (or load) the walk's kernels now, not in the first query

    def continue_plan_ids_from(self, plan_id: int) -> None:
        """Let the next plan id be at least ``plan_id`` (ids stay increasing across restarts)."""
        self._next_plan_id = max(self._next_plan_id, int(plan_id))

    def note_positions(self, step: int, positions: dict[str, tuple[float, float]]) -> None:
        """Positions of every vehicle at ``step`` (call it for EVERY states message): the next
        query at ``step + 1`` takes each vehicle's speed from its displacement over that step
        (``planner_node.intake.speeds``)."""
        self._speeds.note(step, positions)

    def set_map(self, imap: t.IntersectionMap) -> None:
        self.index = MapIndex(imap)
        # each lane's limit: where lead_steps predicts a vehicle SUMO drives freely (intake/lead.py)
        self._lane_limits = {lid: float(ln.speed_limit_mps) for lid, ln in self.index.lanes.items()}
        table = ZoneTable(self.index, self.config.zone_settings())
        self._table = table
        exit_u = np.array([m.exit_u_m for m in table.movements])
        self._slots = SlotBook(table.zone_in, table.zone_out, table.stop_u_m, table.clear_u_m,
                               table.cruise_mps, exit_u, self.config.window_settings())
        self.trajectories.reset()

    def plan(self, snapshot: t.StateSnapshot) -> QueryOutcome:
        """One query with space-time windows (``planner_node.windows``): every vehicle's crossing is
        booked upstream; its trajectory follows the booked profile; the walk makes the set safe."""
        if self.index is None:
            raise PlannerError("no intersection map received yet: the planner needs /dsip/map first")
        cfg = self.config
        t_start = self.clock()
        self._cpu_start = self.cpu_clock()
        stages: list[tuple[str, float]] = []
        # intake: the vehicles to plan, from where (lead_steps: where they will be), along what
        snapshot = self._speeds.apply(snapshot)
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
        # a release is never taken back; ids no longer in the states drop out
        self._released = frozenset(s.id for s in confirmed.released)
        tasks, excluded = confirmed.tasks, confirmed.excluded
        n, n_pts, dt = len(tasks), cfg.horizon_points, cfg.time_step_s
        unplanned = [e.state for e in excluded if e.state is not None] + confirmed.released
        if ahead is not None:
            unplanned = [ahead.get(s.id, s) for s in unplanned]
        obstacles = unplanned_obstacles(unplanned, n_pts, dt, cfg.disks_per_vehicle,
                                        braking=confirmed.released_braking)
        stages.append(("confirm", (self.clock() - t_start) * 1e3))
        plan_id = self._next_plan_id
        self._next_plan_id += 1
        self.queries += 1
        if n == 0:
            self._slots.update(snapshot.time_s, [])
            return self._outcome(snapshot, plan_id, [], np.zeros((0, n_pts, 2)), np.zeros(0, int),
                                 excluded, 0, 0, 0, 0, 0, np.zeros(0, bool), stages, t_start,
                                 handover=confirmed, **lead_counts)
        # windows: every vehicle's crossing booked (or kept) on the conflict zones
        t0 = self.clock()
        leader = lane_leaders(tasks)
        approaches = ap.approaches(self._table, tasks, leader)
        view = self._slots.update(snapshot.time_s, approaches)
        stages.append(("windows", (self.clock() - t0) * 1e3))
        # sampling: the kept trajectories, the others drawn from the prior, again where they miss
        t0 = self.clock()
        trajs = self.trajectories
        trajs.begin(snapshot.time_s)
        conds = ap.conditionings(self._table, approaches, view, cfg.horizon_s)
        cand, keep = trajs.kept(tasks, view.changed)
        fresh = np.nonzero(~keep)[0]
        if fresh.size:
            cand[fresh] = trajs.sample(fresh, tasks, conds, [()] * len(fresh))
        resampled = set(int(b) for b in fresh)
        # a kept trajectory whose extension misses its window, or a sample outside the bounds or its
        # window, is drawn again with several samples per vehicle (the best valid one is taken)
        cand_s = trajs.progress(cand)
        in_window = self._in_windows(cand_s, approaches, view, snapshot.time_s)
        bad = np.nonzero(~(trajs.raw_ok(cand_s, tasks) & in_window))[0]
        if bad.size and cfg.retry_samples > 1:
            cand[bad] = trajs.sample(bad, tasks, conds, [()] * len(bad), retry=True)
            resampled.update(int(b) for b in bad)
        stages.append(("sample", (self.clock() - t0) * 1e3))
        # coordination: CBS over the samples, its disk constraints as space-time boxes on the paths
        heading0 = np.array([task.state.heading_rad for task in tasks])
        length = np.array([task.state.length_m for task in tasks])
        width = np.array([task.state.width_m for task in tasks])
        key = ap.walk_keys(view, tasks, leader)
        t0 = self.clock()
        found = expanded = 0
        calls = 1 if fresh.size else 0
        best_conflicts = None
        budget_exceeded = False
        paths = [task.path_xy_m for task in tasks]
        if cfg.use_cbs:

            def sample(sel: np.ndarray, disks: list[np.ndarray], warm_rows: np.ndarray,
                       it: int) -> np.ndarray:
                sel = np.asarray(sel, dtype=int)
                resampled.update(int(b) for b in sel)
                boxes = [boxes_from_disks(paths[b], d, dt) for b, d in zip(sel, disks, strict=True)]
                return trajs.sample(sel, tasks, conds, boxes, retry=True)

            result = cbs.search_bodies(cand, key, sample, heading0, length, width, self._footprint, cfg.cbs(),
                                       clock=self.clock)
            cand, best_conflicts = result.best.xy, result.best.conflicts
            found, expanded, calls = result.root_conflicts, result.expansions, calls + result.low_level_calls
            budget_exceeded = result.budget_exceeded
        stages.append(("cbs", (self.clock() - t0) * 1e3))
        # safety: what may be executed, the walk, the verification of the whole set
        t0 = self.clock()
        cand_s = trajs.progress(cand)
        raw_ok = trajs.raw_ok(cand_s, tasks)
        in_window = self._in_windows(cand_s, approaches, view, snapshot.time_s)
        ok = raw_ok & in_window & self._valid(cand, tasks)
        hold = ap.stop_lines(self._table, approaches, view, cfg.horizon_s, fb.HOLD_TOLERANCE_M)
        res = fb.resolve(cand, ok, paths,
                         np.array([task.state.speed_mps for task in tasks]),
                         np.array([task.speed_limit_mps for task in tasks]), heading0, length, width,
                         np.lexsort((np.arange(n), key)), self._footprint, dt, self._profiles,
                         obstacles=obstacles, max_total_promotions=cfg.max_total_promotions(n),
                         ref_paths=paths, follow=self._follow,
                         slow_obstacle_mps=math.inf if cfg.protect_uncommitted else cfg.slow_obstacle_mps,
                         hold_m=hold, leader=leader if cfg.leader_stop_check else None,
                         replan_steps=cfg.plan_every_steps, candidate_conflicts=best_conflicts)
        verified = fb.verify(res.xy, heading0, length, width, self._footprint, obstacles=obstacles)
        stages.append(("fallback_verify", (self.clock() - t0) * 1e3))
        # back to the bookings (where the executed trajectories occupy the zones) and the next query
        is_sample = np.asarray(res.source) == fb.SOURCE_SAMPLE
        is_sample &= (np.abs(res.xy - cand) < 1e-9).all(axis=(1, 2))   # a sample is taken as it is
        res_s = np.where(is_sample[:, None], cand_s, progress_of(res.xy))
        for a, occ in zip(approaches, self._occupancy(res_s, approaches, view, snapshot.time_s), strict=True):
            if occ:
                self._slots.commit_occupancy(a.vehicle_id, occ)
        sampled = np.zeros(n, dtype=bool)
        sampled[list(resampled)] = True
        trajs.keep(tasks, res.xy, res_s, is_sample, sampled)
        return self._outcome(snapshot, plan_id, tasks, res.xy, res.source, excluded, found,
                             max(0, found - verified), expanded, calls, verified, res.unresolved,
                             stages, t_start, handover=confirmed, slots=view, hold=hold,
                             budget_exceeded=budget_exceeded,
                             windows_counts={"kept_trajectories": int(np.count_nonzero(~sampled)),
                                             "sampled_trajectories": int(np.count_nonzero(sampled)),
                                             "raw_valid_samples": int(np.count_nonzero(raw_ok & sampled)),
                                             "window_misses": int(np.count_nonzero(~in_window))},
                             **lead_counts)

    # --- the stages' calls with this planner's state ------------------------------------------
    def _occupancy(self, s: np.ndarray, approaches, view: SlotView, now_s: float):
        return ap.occupancy(self._table, self._slots, s, approaches, view, now_s, self.config.horizon_s,
                            self.config.time_step_s)

    def _in_windows(self, s: np.ndarray, approaches, view: SlotView, now_s: float) -> np.ndarray:
        # half the booking margin: the walk checks the exact footprints
        return ap.in_windows(self._slots, self._occupancy(s, approaches, view, now_s), approaches,
                             self.config.window_margin_s / 2)

    def _valid(self, xy: np.ndarray, tasks: list[VehicleTask]) -> np.ndarray:
        cfg = self.config
        return valid_trajectories(
            xy, np.stack([task.path_xy_m for task in tasks]),
            np.array([task.state.speed_mps for task in tasks]),
            np.array([task.speed_limit_mps for task in tasks]), self.index.bounds,
            map_margin_m=cfg.map_margin_m, max_speed_margin_mps=cfg.max_speed_margin_mps,
            max_step_accel_mps2=cfg.max_step_accel_mps2, max_accel_mps2=cfg.max_accel_mps2,
            max_lane_deviation_m=cfg.max_lane_deviation_m, dt_s=cfg.time_step_s)

    def _outcome(self, snapshot: t.StateSnapshot, plan_id: int, tasks: list[VehicleTask], xy: np.ndarray,
                 source: np.ndarray, excluded: list, found: int, resolved: int, expanded: int,
                 calls: int, verified: int, unresolved: np.ndarray,
                 stages: list[tuple[str, float]], t_start: float,
                 handover: Confirmation | None = None, lead_on_plan: int = 0,
                 lead_straight: int = 0, slots: SlotView | None = None,
                 hold: np.ndarray | None = None,
                 windows_counts: dict[str, int] | None = None,
                 budget_exceeded: bool = False) -> QueryOutcome:
        cfg = self.config
        trajs = []
        if tasks:
            heading0 = np.array([task.state.heading_rad for task in tasks])
            headings = trajectory_headings(xy, heading0, np.array([task.state.length_m for task in tasks]))
            # speeds from the displacement per step, the first the vehicle's own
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
