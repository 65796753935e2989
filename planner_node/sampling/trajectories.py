"""The query's trajectories from the profile sampler: window-conditioned samples of each vehicle's
progress s(t), placed on its lane path (the executed trajectory is that, nothing else), and the
verified ones kept, shifted, for the next queries (incremental re-planning).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from planner_node.intake.confirmation import VehicleTask, project
from planner_node.intake.paths import points_along, points_along_each
from planner_node.sampling.representation import SAMPLE_BOUNDS
from planner_node.windows.conditioning import Conditioning, progress_of

if TYPE_CHECKING:
    from planner_node.config import PlannerConfig

A0_RANGE_MPS2 = (-4.5, 2.5)     # a new sample's start acceleration: its last trajectory's, within this
KEEP_SPEED_TOLERANCE_MPS = 0.2  # a kept trajectory's speed now and the vehicle's agree this well
STANDING_M = 0.05               # a kept trajectory moving less than this over its second half stands


def build_profile_sampler(config: PlannerConfig):
    """The window-conditioned profile sampler of the shipped (or configured) checkpoint."""
    from planner_node.sampling.checkpoint import load_default_profile_prior, load_profile_prior
    from planner_node.sampling.sampler import ProfileSampler, ProfileSamplerConfig

    prior = (load_profile_prior(config.profile_checkpoint) if config.profile_checkpoint
             else load_default_profile_prior())
    return ProfileSampler(prior, ProfileSamplerConfig(num_steps=config.denoise_steps, seed=config.seed,
                                                      threads=config.torch_threads))


class Trajectories:
    """The sampled and kept trajectories of the queries. Per query: ``begin(now_s)``, then ``kept``
    and ``sample`` (any number of calls; CBS samples again), ``progress`` and ``raw_ok`` of what
    was drawn, and ``keep`` with what the walk committed.

    ``sampler``: anything with ``sample(queries) -> .best_s_m`` (B, T) and
    ``with_samples_per_query(n)`` (``planner_node.sampling.sampler.ProfileSampler``, or a test's
    double)."""

    def __init__(self, config: PlannerConfig, sampler) -> None:
        self.config = config
        self.sampler = sampler
        self._retry_sampler = None
        # id -> (start time, (T, 2) points, age in queries, (T,) progress along its path)
        self._kept: dict[str, tuple[float, np.ndarray, int, np.ndarray]] = {}
        self._drawn: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._now = 0.0

    @property
    def kept_ids(self) -> frozenset[str]:
        return frozenset(self._kept)

    def reset(self) -> None:
        """Forget the kept trajectories (a new map)."""
        self._kept = {}

    def begin(self, now_s: float) -> None:
        """A new query at ``now_s``: nothing drawn yet."""
        self._now = now_s
        self._drawn = {}        # row -> [(xy, s)] of every trajectory this query drew for it

    def kept(self, tasks: list[VehicleTask], changed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Incremental re-planning: (n, T, 2) trajectories and (n,) bool kept. A vehicle whose
        booking did not change (``changed``) keeps its last verified diffusion trajectory, shifted
        by the time since and extended at its end at its last speed, while it is on it (in place
        and in speed) and for at most ``keep_max_queries`` queries in a row (the extension stays a
        short tail), or longer when it ends standing (a queued vehicle: its extension is that
        standstill); the rest are sampled anew."""
        cfg = self.config
        n, n_pts, dt = len(tasks), cfg.horizon_points, cfg.time_step_s
        out = np.zeros((n, n_pts, 2))
        keep = np.zeros(n, dtype=bool)
        for b, task in enumerate(tasks):
            prev = self._kept.get(task.state.id)
            if prev is None or changed[b]:
                continue
            start, xy, age, s_prev = prev
            # past the age limit only a trajectory that ends standing (its second half at rest):
            # its extension is that standstill, what a new sample of a waiting vehicle is too
            if age >= cfg.keep_max_queries and s_prev[-1] - s_prev[n_pts // 2] > STANDING_M:
                continue
            k = round((self._now - start) / dt)
            if not 0 < k < n_pts - 2:
                continue
            if np.hypot(xy[k, 0] - task.state.x_m, xy[k, 1] - task.state.y_m) > cfg.keep_tolerance_m:
                continue
            # on it in speed too (a vehicle that drove another plan may pass close at another speed)
            if abs((s_prev[k] - s_prev[k - 1]) / dt - task.state.speed_mps) > KEEP_SPEED_TOLERANCE_MPS:
                continue
            part = xy[k:]
            s = s_prev[k:] - s_prev[k]
            v_end = (s[-1] - s[-2]) / dt
            a_end = (s[-1] - 2 * s[-2] + s[-3]) / (dt * dt)
            # the tail goes on at the trajectory's last acceleration (no jump in acceleration),
            # within 0 and the speed limit
            v_ext = np.clip(v_end + a_end * dt * np.arange(1, k + 1), 0.0, task.speed_limit_mps)
            end_m = project(task.path_xy_m, part[-1])[0]      # where the kept part ends on the path
            tail = points_along(task.path_xy_m, end_m + np.cumsum(v_ext) * dt)
            out[b] = np.concatenate([part, tail])[:n_pts]
            self._drawn.setdefault(b, []).append((out[b], np.concatenate([s, s[-1] + np.cumsum(v_ext) * dt])))
            keep[b] = True
        return out, keep

    def sample(self, rows: np.ndarray, tasks: list[VehicleTask], conds: list[Conditioning],
               boxes: list[tuple], retry: bool = False) -> np.ndarray:
        """(m, T, 2): one window-conditioned diffusion sample per row, placed on its path, with the
        space-time ``boxes`` of each row (CBS's constraints; with ``retry``, the best of
        ``retry_samples`` samples)."""
        from planner_node.sampling.sampler import ProfileQuery

        queries = []
        for b, bx in zip(rows, boxes, strict=True):
            task, c = tasks[int(b)], conds[int(b)]
            a0 = self._accel_now(task)
            queries.append(ProfileQuery(max(task.state.speed_mps, 0.0), a0, (c.t_w_s, c.s_w_m, c.v_w_mps),
                                        task.speed_limit_mps, c.curve, bx))
        sampler = self.sampler
        if retry:
            if self._retry_sampler is None:
                self._retry_sampler = sampler.with_samples_per_query(self.config.retry_samples)
            sampler = self._retry_sampler
        out = sampler.sample(queries)
        s = np.maximum.accumulate(np.maximum(out.best_s_m, 0.0), axis=1)
        xy = points_along_each([tasks[int(b)].path_xy_m for b in rows], s)
        for r, b in enumerate(rows):
            self._drawn.setdefault(int(b), []).append((xy[r], s[r]))
        return xy

    def progress(self, xy: np.ndarray) -> np.ndarray:
        """(n, T) progress along the path of each row's trajectory: the drawn (or kept) profile it
        was placed from, so that its kinematics are the sample's own, not the chords between the
        placed points."""
        s = progress_of(xy)
        for b, drawn in self._drawn.items():
            for pts, prog in drawn:
                if np.array_equal(pts, xy[b]):
                    s[b] = prog
                    break
        return s

    def raw_ok(self, s: np.ndarray, tasks: list[VehicleTask]) -> np.ndarray:
        """(n,) bool: each trajectory's progress ``s`` (n, T) is within the kinematic bounds of a raw
        sample (``planner_node.sampling.representation.SAMPLE_BOUNDS``), from its start speed on."""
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

    def keep(self, tasks: list[VehicleTask], xy: np.ndarray, s: np.ndarray, executed: np.ndarray,
             sampled: np.ndarray) -> None:
        """What the next queries may keep: the trajectories executed as drawn (``executed``), aged by
        one query unless ``sampled`` by this one; departed vehicles and fallbacks drop out."""
        ages = {vid: kept[2] for vid, kept in self._kept.items()}
        self._kept = {task.state.id: (self._now, xy[b].copy(),
                                      0 if sampled[b] else ages.get(task.state.id, 0) + 1, s[b].copy())
                      for b, task in enumerate(tasks) if executed[b]}

    def _accel_now(self, task: VehicleTask) -> float:
        """The acceleration the vehicle's last trajectory had at this time (0 without one), so that a
        new sample starts where the executed motion is (no jump in acceleration)."""
        kept = self._kept.get(task.state.id)
        if kept is None:
            return 0.0
        start, _, _, s = kept
        dt = self.config.time_step_s
        v = np.diff(s) / dt
        k = max(1, min(len(v) - 1, round((self._now - start) / dt)))
        return float(np.clip((v[k] - v[k - 1]) / dt, *A0_RANGE_MPS2))
