"""Safe-by-construction fallback and the final verification of a whole plan set.

``resolve(...)`` walks the vehicles in priority order (``priority_order``: index 0 goes first) and
commits one trajectory per vehicle so that each committed trajectory is conflict-free against
everything committed before it, against fixed obstacles (vehicles that could not be planned,
predicted at constant velocity) and against the vehicles not committed yet, each represented by
its hardest stop (whatever is committed must leave every later vehicle that way out; with
``slow_obstacle_mps`` only the slow ones, which cannot get out of the way). A vehicle keeps its
diffusion sample when that sample is valid, clear and not past its hold line; otherwise it
yields along its path: first with the car-following profile of ``planner_node.safety.yielding`` behind
what it runs into (``SOURCE_FOLLOW``), else with the gentlest clear speed profile from
``profiles`` (``SOURCE_YIELD``: keep going, slow down, stop; stopping profiles end at rest inside
the horizon). When even the hardest stop is not clear (something will hit the vehicle from behind
or it already stands in another's way), the vehicle is promoted in front of the vehicles it
conflicts with and the walk resumes from there, so those vehicles yield to it; after
``max_promotions`` the hardest stop is kept and the pair is reported unresolved.

Across queries, a follower whose leader (the vehicle ahead on its lane) has committed keeps a
candidate only where it can still stop behind the leader after what is executed before the next
query (``leader``; see ``resolve``).

By construction the committed set is pairwise conflict-free except for reported unresolved pairs;
``verify`` re-checks the whole set with ``detect_conflicts`` independently of the walk.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner_node.coordination.conflict_kernels import zero_rows
from planner_node.coordination.conflicts import (
    TRAIL_FRACTION,
    Bodies,
    Conflicts,
    FootprintModel,
    against_rows,
    body_disks,
    chunk_boxes,
    conflicts_against,
    detect_conflicts,
    trajectory_headings,
)
from planner_node.intake.paths import points_along, points_along_each
from planner_node.numba_cache import f64
from planner_node.safety import follow_kernels, walk_kernel, yielding


@dataclass(frozen=True)
class FallbackProfiles:
    """Speed profiles tried for a yielding vehicle, in order of preference."""

    keep_going_accel_mps2: tuple[float, ...] = (1.0, 0.0)    # for invalid samples without conflicts
    slow_fractions: tuple[float, ...] = (0.75, 0.5, 0.25)   # slow down to v0 * f and hold (follow)
    slow_decel_mps2: float = 2.0
    stop_decels_mps2: tuple[float, ...] = (1.5, 3.0, 4.5)
    emergency_decels_mps2: tuple[float, ...] = (6.0, 8.0)   # last resort, never above 9 m/s^2
    accel_max_mps2: float = 2.6

    def __post_init__(self) -> None:
        for d in (*self.stop_decels_mps2, *self.emergency_decels_mps2):
            if not 0 < d <= 9.0:
                raise ValueError(f"fallback deceleration {d} m/s^2 must be in (0, 9]")
        if not self.stop_decels_mps2:
            raise ValueError("at least one stopping deceleration is needed")


SOURCE_SAMPLE = 0
SOURCE_YIELD = 1      # a profile of the ladder (keep going / slow down / stop)
SOURCE_FOLLOW = 2     # car-following behind the blockers along the path (planner_node.safety.yielding)

HOLD_TOLERANCE_M = 0.05     # a sample may end this far past its hold line (rounding of the projection)
SLOW_MPS = 2.0              # slow_obstacle_mps: without protect_uncommitted, only these are obstacles


def speed_profiles(v0_mps: float, v_limit_mps: float, n_points: int, dt_s: float,
                   profiles: FallbackProfiles) -> tuple[np.ndarray, np.ndarray]:
    """Arc length travelled (m, T) and whether each profile stops, for every candidate profile."""
    v0 = max(float(v0_mps), 0.0)
    v_limit_mps = max(float(v_limit_mps), v0)      # never a speed jump down to the limit
    t_total = (n_points - 1) * dt_s
    accels = []
    stops = []
    floors = []
    for a in profiles.keep_going_accel_mps2:
        accels.append(min(a, profiles.accel_max_mps2))
        stops.append(False)
        floors.append(0.0)
    for f in profiles.slow_fractions:
        accels.append(-profiles.slow_decel_mps2)
        stops.append(False)
        floors.append(v0 * f)
    for d in (*profiles.stop_decels_mps2, *profiles.emergency_decels_mps2):
        # come to rest one step before the horizon ends
        accels.append(-max(d, v0 / (t_total - dt_s) if t_total > dt_s else d))
        stops.append(True)
        floors.append(0.0)
    a = np.asarray(accels)[:, None]
    floor = np.minimum(np.asarray(floors), v0)[:, None]
    # constant acceleration clipped to [floor, limit]: monotone, so the clip is exact per step
    v = np.clip(v0 + a * (np.arange(n_points) * dt_s)[None, :], floor, v_limit_mps)
    v = np.maximum(v, 0.0)
    s = np.concatenate([np.zeros((len(accels), 1)), np.cumsum((v[:, :-1] + v[:, 1:]) * 0.5 * dt_s, axis=1)],
                       axis=1)
    return s, np.asarray(stops)


def hardest_decel_mps2(profiles: FallbackProfiles) -> float:
    """The ladder's hardest deceleration: that of its last profile (``speed_profiles``' order)."""
    return float((*profiles.stop_decels_mps2, *profiles.emergency_decels_mps2)[-1])


def hardest_stop_arcs(v0_mps: np.ndarray, n_points: int, dt_s: float,
                      profiles: FallbackProfiles) -> np.ndarray:
    """(n, T) arc lengths of each vehicle's hardest stop: the last profile of ``speed_profiles``
    (the hardest deceleration of the ladder, or harder to come to rest one step before the horizon
    ends), for many vehicles at once."""
    v0 = np.maximum(np.asarray(v0_mps, dtype=float), 0.0)[:, None]
    t_total = (n_points - 1) * dt_s
    d = hardest_decel_mps2(profiles)
    decel = np.maximum(d, v0 / (t_total - dt_s)) if t_total > dt_s else np.full_like(v0, d)
    v = np.maximum(v0 - decel * (np.arange(n_points) * dt_s)[None, :], 0.0)
    return np.concatenate([np.zeros((len(v), 1)), np.cumsum((v[:, :-1] + v[:, 1:]) * 0.5 * dt_s, axis=1)],
                          axis=1)


@dataclass(frozen=True, eq=False)
class Resolution:
    xy: np.ndarray              # (n, T, 2) committed trajectories
    source: np.ndarray          # (n,) SOURCE_SAMPLE / SOURCE_YIELD
    unresolved: np.ndarray      # (n,) bool: even the hardest stop conflicts with something
    promotions: int
    order: np.ndarray           # final priority order


def resolve(candidates: np.ndarray, candidate_ok: np.ndarray, paths: list[np.ndarray],
            v0_mps: np.ndarray, v_limit_mps: np.ndarray, heading0_rad: np.ndarray,
            length_m: np.ndarray, width_m: np.ndarray, priority_order: np.ndarray,
            model: FootprintModel, dt_s: float, profiles: FallbackProfiles,
            obstacles: Bodies | None = None, max_promotions: int = 2,
            max_total_promotions: int = 12, ref_paths: list[np.ndarray] | None = None,
            follow: yielding.FollowLimits | None = None, follow_iters: int = 3,
            slow_obstacle_mps: float = math.inf, hold_m: np.ndarray | None = None,
            leader: np.ndarray | None = None, replan_steps: int = 4,
            candidate_conflicts: Conflicts | None = None) -> Resolution:
    """See the module docstring. With ``follow`` and ``ref_paths`` (each vehicle's reference path),
    a vehicle whose sample is not clear first tries the car-following profile along its reference
    path behind the committed trajectories it runs into (``SOURCE_FOLLOW``, up to ``follow_iters``
    rounds of adding the blockers it still meets), before the ladder of ``profiles``. The vehicles
    settled by their sample or their car-following profile are walked by ``walk_kernel.walk`` in
    one compiled call, the others (the ladder, a promotion) by the loop here, which then hands the
    walk back to the kernel.

    ``hold_m`` (arc length along each reference path to a line the vehicle must not pass in this
    query, ``inf`` = none; the stop line of a vehicle booked beyond the horizon): a sample that
    ends past its line is not taken, and the follow profile keeps the line as a ceiling.

    ``slow_obstacle_mps``: the uncommitted vehicles at or below this speed are obstacles (their
    hardest stop) for every vehicle walked before them; ``inf`` (the default): all of them. A
    leader's sample that brakes harder than the vehicle right behind it can follow is then not
    taken, instead of leaving the follower unresolved: with only the slow vehicles (``SLOW_MPS``)
    as obstacles, a follower 1.8 m behind at 6.8 m/s whose leader's sample braked at 4.5 m/s^2 was
    promoted in front of it, committed its own sample, the leader then had nothing clear, and the
    two swapped until the promotions ran out (8-lane MaxD, guidance only).

    ``leader`` (n,) int: the vehicle ahead of each vehicle on its lane (-1: none). A vehicle whose
    leader has committed keeps a candidate only where, after ``replan_steps`` (what is executed
    before the next query), its hardest stop from there still clears the leader's hardest stop
    from the leader's committed state there (``keeps_leader``); the ladder prefers such profiles
    and takes another only when none is. Without it a follower's clear sample could bring it, in
    those steps, so close behind a slower leader that no plan of the next query could protect it
    (an unresolved follower and a 1.39 m gap were measured at 8-lane MaxD, guidance only).

    ``candidate_conflicts``: ``detect_conflicts`` of all of ``candidates`` (their bodies from
    ``trajectory_headings`` and ``body_disks``, as here), when the caller has them already (the
    query detects them for its report and for CBS); the walk then takes the pairs of valid
    candidates from it instead of detecting them again (pairs are checked one by one, so those
    are the pairs a detection among the valid candidates alone finds)."""
    n, t = candidates.shape[:2]
    d = model.disks_per_vehicle

    holds = None if hold_m is None or ref_paths is None else np.asarray(hold_m, dtype=float)

    frames: dict[int, tuple] = {}        # per vehicle, once per walk (promotions walk vehicles again)
    envelopes: dict[int, tuple] = {}

    def path_frame(v: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Vehicle v's reference path, its arc lengths, and the arc length of v's start on it."""
        got = frames.get(v)
        if got is None:
            got = frames[v] = _path_frame(v)
        return got

    from_start: list[tuple[np.ndarray, np.ndarray]] = []

    def envelope(v: int) -> tuple[np.ndarray, np.ndarray]:
        """v's curve-speed envelope (``yielding.curve_speed_envelope``); every vehicle's at the
        first ask, in one batch (most vehicles of a busy query ask)."""
        got = envelopes.get(v)
        if got is None:
            if not from_start:
                from_start.extend(yielding.curve_speed_envelopes(ref_paths, follow))
            cum, cap = from_start[v]
            got = envelopes[v] = (cum - path_frame(v)[2], cap)
        return got

    coarse_frames: dict[int, tuple] = {}

    def coarse_frame(v: int) -> tuple[np.ndarray, np.ndarray]:
        """Vehicle v's reference path at 2 m (``yielding.blocker_ceilings``' search) and its arc lengths."""
        got = coarse_frames.get(v)
        if got is None:
            path = path_frame(v)[0]
            coarse = f(path[::2] if len(path) > 4 else path)
            got = coarse_frames[v] = (coarse, f(yielding.arc_lengths(coarse)))
        return got

    def _path_frame(v: int) -> tuple[np.ndarray, np.ndarray, float]:
        path = np.asarray(ref_paths[v], dtype=float)
        cum = yielding.arc_lengths(path)
        s0 = 0.0 if np.array_equal(path[0], start_xy[v]) else float(
            yielding.project(path, cum, start_xy[v][None])[0][0])
        return path, cum, s0

    stacked: list[np.ndarray] = []      # every reference path, arc lengths and start, when of one shape

    def all_frames() -> None:
        """Every vehicle's ``path_frame`` in one compiled call (``walk_kernel.path_frames``: the same
        values as ``_path_frame``'s one by one), when the reference paths have one shape, as the
        query's do (``confirm`` samples them so); else they are made one by one when asked."""
        if ref_paths is None or n == 0 or any(np.shape(p) != np.shape(ref_paths[0]) for p in ref_paths):
            return
        paths = f(np.stack([np.asarray(p, dtype=float) for p in ref_paths]))
        if paths.ndim != 3 or paths.shape[1] < 1 or paths.shape[2] != 2:
            return
        cums, s0s = walk_kernel.path_frames(paths, f(start_xy))
        stacked.extend((paths, cums, s0s))
        for v in range(n):
            frames[v] = (paths[v], cums[v], float(s0s[v]))

    def end_arcs(rows: np.ndarray) -> np.ndarray:
        """Arc length from its start along its reference path where each vehicle of ``rows``
        ends its sample."""
        if stacked:
            return (walk_kernel.end_arcs(stacked[0], stacked[1], np.asarray(rows, dtype=np.int64),
                                     f(candidates[:, -1])) - stacked[2][rows])
        return np.array([yielding.project(*path_frame(int(v))[:2], candidates[v, -1][None])[0][0]
                         - path_frame(int(v))[2] for v in rows], dtype=float)

    f = f64
    heads0, trails = f(heading0_rad), f(np.asarray(length_m, dtype=float) * TRAIL_FRACTION)
    lengths, widths = f(length_m), f(width_m)

    # Promotions walk vehicles again, and a vehicle walked again always has the same ladder
    ladders: dict[int, tuple] = {}

    def ladder(v: int) -> tuple:
        """(arc lengths, points, bodies, boxes) of v's stop-ladder profiles along ``paths[v]``."""
        got = ladders.get(v)
        if got is None:
            s, _ = speed_profiles(v0_mps[v], v_limit_mps[v], t, dt_s, profiles)
            prof = points_along(paths[v], s)
            prof += (start_xy[v] - prof[:, :1])            # start exactly at the current position
            pb = body_disks(prof, trajectory_headings(prof, np.full(len(prof), heading0_rad[v]),
                                                      np.full(len(prof), length_m[v])),
                            np.full(len(prof), length_m[v]), np.full(len(prof), width_m[v]), d)
            got = ladders[v] = (s, prof, pb, chunk_boxes(pb, model))
        return got

    kk_re = min(max(int(replan_steps), 1), t - 2)
    # the ladder's last rows (speed_profiles' order): its emergency stops
    n_ladder = (len(profiles.keep_going_accel_mps2) + len(profiles.slow_fractions)
                + len(profiles.stop_decels_mps2) + len(profiles.emergency_decels_mps2))
    emergency_rows = np.arange(n_ladder) >= n_ladder - len(profiles.emergency_decels_mps2)
    lead_of = None if leader is None or ref_paths is None else np.asarray(leader, dtype=int)
    lead_hard: dict[int, tuple] = {}       # committed leader -> its hardest-stop continuation

    d_hard = hardest_decel_mps2(profiles)

    def continuation(v: int, xy: np.ndarray) -> tuple[Bodies, tuple[np.ndarray, np.ndarray]]:
        """Bodies and boxes of rows ``xy`` (m, T, 2) of vehicle v followed up to ``kk_re`` steps,
        then braking along v's reference path with the hardest stop of the ladder
        (``hardest_stop_arcs``), in one compiled call (``walk_kernel.continuation``)."""
        path, cum, _ = path_frame(v)
        centers, radius, corners, lo, hi = walk_kernel.continuation(
            f(xy), kk_re, f(path), f(cum), d_hard, float(dt_s), float(heads0[v]), float(trails[v]),
            float(lengths[v]), float(widths[v]), d, float(model.gap_m / 2), int(model.chunk_steps))
        return Bodies(centers, radius, corners), (lo, hi)

    own_cont: dict[tuple[int, bytes], tuple] = {}

    def keeps_leader(v: int, xy: np.ndarray) -> np.ndarray:
        """(m,) bool: which rows of ``xy`` leave v, at the next query, able to stop behind its
        committed leader braking as hard as it can (all True without a committed leader)."""
        u = -1 if lead_of is None else int(lead_of[v])
        if u < 0 or not done[u]:
            return np.ones(xy.shape[0], dtype=bool)
        got = lead_hard.get(u)
        if got is None:
            body, boxes = continuation(u, xy_out[u][None])
            got = lead_hard[u] = (body, boxes, (boxes[0].min(axis=1), boxes[1].max(axis=1)))
        key = (v, xy.tobytes())         # v's own continuations do not depend on the leader
        mine = own_cont.get(key)
        if mine is None:
            mine = own_cont[key] = continuation(v, xy)
        return ~against_rows(mine[0], mine[1], got[0], got[1], model, got[2],
                             np.zeros(1, dtype=np.int64))[:, 0]

    def keeps_leader_one(v: int, xy: np.ndarray) -> bool:
        return bool(keeps_leader(v, xy[None])[0])

    def try_follow(v: int, k: int) -> tuple | None:
        """v's car-following profile behind the first ``k`` committed rows and the uncommitted
        hardest stops, as (xy, body, boxes) when one is clear, else None: a car-following policy
        of its own (not the rejected sample's speeds, which may wait for nothing), accelerating
        to the limit, slowing for curves, staying behind the blockers it meets (up to
        ``follow_iters`` rounds of them), keeping the hold line; one compiled call
        (``follow_kernels.follow_behind``)."""
        path, _, s0 = path_frame(v)
        env_s, env_v = envelope(v)
        coarse, coarse_cum = coarse_frame(v)
        hold = math.inf if holds is None else float(holds[v])
        s_rows = soft_rows(v)
        clear, xy, centers, radius, corners, lo, hi = follow_kernels.follow_behind(
            f(path), float(s0), coarse, coarse_cum, f(env_s), f(env_v), float(v0_mps[v]),
            float(v_limit_mps[v]), hold, float(start_xy[v][0]), float(start_xy[v][1]), float(lengths[v]),
            float(dt_s), float(follow.accel_mps2), float(follow.decel_mps2), float(follow.max_decel_mps2),
            float(width_m[v] / 2 + model.gap_m),
            float(follow.aligned_cos), float(follow.buffer_m), float(heads0[v]), float(trails[v]),
            float(widths[v]), d, float(model.gap_m / 2), int(model.chunk_steps),
            store.centers, store.radius, store.corners, store_lo, store_hi, store_glo, store_ghi, int(k),
            *soft_arrays, s_rows, float(model.gap_m), float(model.clearance_m), float(model.tolerance_m),
            int(follow_iters) + 2)
        if not clear:
            return None
        return xy, Bodies(centers, radius, corners), (lo[0], hi[0])

    cand_heads = trajectory_headings(candidates, heading0_rad, length_m)
    cand_bodies = body_disks(candidates, cand_heads, length_m, width_m, d)
    n_obs = 0 if obstacles is None else obstacles.n
    # committed storage: obstacles first, then vehicles in commit order
    store = Bodies.empty_like(cand_bodies, n_obs + n)
    cand_lo, cand_hi = chunk_boxes(cand_bodies, model)
    store_lo = np.zeros((n_obs + n, *cand_lo.shape[1:]))
    store_hi = np.zeros_like(store_lo)
    if n_obs:
        store_lo[:n_obs], store_hi[:n_obs] = chunk_boxes(obstacles, model)
    # whole-horizon boxes of the committed rows, kept alongside (the broad phase of every check)
    store_glo, store_ghi = store_lo.min(axis=1), store_hi.max(axis=1)
    if n_obs:
        store.centers[:n_obs] = obstacles.centers
        store.radius[:n_obs] = obstacles.radius
        store.corners[:n_obs] = obstacles.corners
    owner = np.full(n_obs + n, -1)            # vehicle index of each committed row (-1 = obstacle)
    # every committed row's index: the walk's checks go straight to the kernel
    # (conflicts.against_rows), which wants int64 rows and float64 arrays, as these are
    every = np.arange(n_obs + n, dtype=np.int64)
    xy_out = np.array(candidates, dtype=float)
    source = np.full(n, SOURCE_SAMPLE)
    unresolved = np.zeros(n, dtype=bool)
    promoted = np.zeros(n, dtype=int)
    order = list(np.asarray(priority_order, dtype=int))
    start_xy = candidates[:, 0]
    all_frames()
    # candidate-vs-candidate and candidate-vs-obstacle conflicts, computed once for the whole walk
    ok_idx = np.nonzero(candidate_ok)[0]
    pair = np.zeros((n, n), dtype=bool)
    if candidate_conflicts is not None:
        ci, cj = np.asarray(candidate_conflicts.i, dtype=int), np.asarray(candidate_conflicts.j, dtype=int)
        if ci.size and max(int(ci.max()), int(cj.max())) >= n:
            raise ValueError(f"candidate_conflicts name vehicles beyond the {n} candidates")
        ok_b = np.asarray(candidate_ok, dtype=bool)
        both = ok_b[ci] & ok_b[cj]
        pair[ci[both], cj[both]] = True
        pair[cj[both], ci[both]] = True
    elif ok_idx.size >= 2:
        found = detect_conflicts(cand_bodies.take(ok_idx), model)
        pair[ok_idx[found.i], ok_idx[found.j]] = True
        pair[ok_idx[found.j], ok_idx[found.i]] = True
    vs_obs = (conflicts_against(cand_bodies, obstacles, model).any(axis=1) if n_obs
              else np.zeros(n, dtype=bool))
    # samples not taken whatever they meet: those that end past their hold line
    past_hold = np.zeros(n, dtype=bool)
    valid = np.asarray(candidate_ok, dtype=bool)
    held = valid & np.isfinite(holds) if holds is not None else np.zeros(n, dtype=bool)
    rows = np.nonzero(held)[0]
    if rows.size:
        past_hold[rows] = end_arcs(rows) > holds[rows] + HOLD_TOLERANCE_M
    # the vehicles not committed yet (or the slow ones only): their hardest stop along their path is
    # an obstacle for everything committed before them, so that no earlier commitment drives into,
    # or brakes in front of, a vehicle that can do nothing about it (found as unresolved conflicts
    # and gridlock in the junction otherwise)
    protected = np.nonzero(np.asarray(v0_mps, dtype=float) <= slow_obstacle_mps)[0]
    soft = None
    if protected.size:
        hard_s = hardest_stop_arcs(np.asarray(v0_mps, dtype=float)[protected], t, dt_s, profiles)
        soft_xy = points_along_each([paths[u] for u in protected], hard_s)
        soft_xy += start_xy[protected][:, None] - soft_xy[:, :1]
        soft = body_disks(soft_xy, trajectory_headings(soft_xy, heading0_rad[protected],
                                                       length_m[protected]),
                          length_m[protected], width_m[protected], d)
        soft_lo, soft_hi = chunk_boxes(soft, model)
        soft_glo, soft_ghi = soft_lo.min(axis=1), soft_hi.max(axis=1)
    done = np.zeros(n, dtype=bool)

    def soft_rows(v: int) -> np.ndarray:
        """Indices into ``protected`` of the uncommitted vehicles (but v): what v must not run into."""
        if soft is None:
            return np.zeros(0, dtype=np.int64)
        return np.nonzero(~done[protected] & (protected != v))[0]

    # the uncommitted hardest stops as the kernels take them (none: no rows)
    if soft is not None:
        soft_arrays = (soft.centers, soft.radius, soft.corners, soft_lo, soft_hi, soft_glo, soft_ghi)
    else:
        soft_arrays = zero_rows(0, t, d, cand_lo.shape[1])

    def soft_hits(body: Bodies, boxes, v: int) -> np.ndarray:
        """Indices into ``protected`` of the uncommitted vehicles that ``body`` (one row) runs into."""
        if soft is None:
            return np.zeros(0, dtype=int)
        cand = soft_rows(v)
        if cand.size == 0:
            return cand
        hit = against_rows(body, boxes, soft, (soft_lo, soft_hi), model, (soft_glo, soft_ghi), cand)[0]
        return cand[hit]

    def soft_clear_rows(bodies: Bodies, boxes, v: int) -> np.ndarray:
        """(rows,) bool: which rows of ``bodies`` run into no uncommitted vehicle (``soft_hits``
        of every row, in one batch)."""
        cand = np.nonzero(~done[protected] & (protected != v))[0]
        if cand.size == 0:
            return np.ones(bodies.n, dtype=bool)
        return ~against_rows(bodies, boxes, soft, (soft_lo, soft_hi), model, (soft_glo, soft_ghi),
                             cand).any(axis=1)

    is_sample = np.zeros(n_obs + n, dtype=bool)     # committed row holds its vehicle's own candidate
    pos = 0
    promotions = 0
    kernel_walk = None
    if follow is not None and ref_paths is not None and n:
        kernel_walk = _kernel_walk(
            candidates, cand_bodies, cand_lo, cand_hi,
            ~np.asarray(candidate_ok, dtype=bool) | vs_obs | past_hold, pair,
            (store.centers, store.radius, store.corners, store_lo, store_hi, store_glo, store_ghi), owner,
            is_sample, xy_out, source, unresolved, done, [path_frame(v) for v in range(n)],
            [envelope(v) for v in range(n)], v0_mps, v_limit_mps, holds, lengths, widths, heads0, trails,
            soft_arrays, soft is not None, protected, lead_of,
            (dt_s, follow.accel_mps2, follow.decel_mps2, follow.max_decel_mps2, follow.aligned_cos,
             follow.buffer_m, model.gap_m, model.clearance_m, model.tolerance_m, d_hard, model.gap_m / 2),
            (d, model.chunk_steps, follow_iters + 2, kk_re, SOURCE_SAMPLE, SOURCE_FOLLOW), n_obs)
    while pos < len(order):
        if kernel_walk is not None:
            pos = kernel_walk(order, pos)
            lead_hard.clear()       # the kernel's commitments invalidate leaders' continuations
            if pos >= len(order):
                break
        v = order[pos]
        k = n_obs + pos
        committed = store.head(k)
        committed_boxes = (store_lo[:k], store_hi[:k])
        chosen_xy = None
        chosen_bodies = None
        unresolved[v] = False       # walked again after a promotion: only its last choice counts
        if candidate_ok[v] and not vs_obs[v] and not past_hold[v]:
            single = cand_bodies.row(v)
            rows = np.arange(n_obs, k)
            sample_rows = rows[is_sample[n_obs:k]]
            yield_rows = rows[~is_sample[n_obs:k]]
            clear = not pair[v, owner[sample_rows]].any()
            if clear and yield_rows.size:
                clear = not against_rows(
                    single, (cand_lo[v:v + 1], cand_hi[v:v + 1]), committed, committed_boxes, model,
                    (store_glo[:k], store_ghi[:k]), yield_rows).any()
            if clear and soft is not None:
                clear = soft_hits(single, (cand_lo[v:v + 1], cand_hi[v:v + 1]), v).size == 0
            if clear:
                clear = keeps_leader_one(v, candidates[v])
            if clear:
                chosen_xy, chosen_bodies, src = candidates[v], single, SOURCE_SAMPLE
                chosen_boxes = (cand_lo[v], cand_hi[v])
        followed_anyway = None      # a clear car-following profile that does not keep the leader
        if chosen_xy is None and follow is not None and ref_paths is not None:
            got = try_follow(v, k)
            if got is not None and keeps_leader_one(v, got[0]):
                chosen_xy, chosen_bodies, chosen_boxes = got
                src = SOURCE_FOLLOW
            elif got is not None:
                followed_anyway = got
        if chosen_xy is None:
            s, prof, pb, pb_boxes = ladder(v)
            hit_mat = against_rows(pb, pb_boxes, committed, committed_boxes, model,
                                   (store_glo[:k], store_ghi[:k]), every[:k])
            clear = np.nonzero(~hit_mat.any(axis=1))[0]
            if clear.size > 1 and holds is not None and np.isfinite(holds[v]):
                within = clear[s[clear, -1] <= holds[v] + HOLD_TOLERANCE_M]
                if within.size:
                    clear = within          # the hold line too, when some clear profile keeps it
            if clear.size > 1 and soft is not None:
                keep = soft_clear_rows(pb.take(clear), (pb_boxes[0][clear], pb_boxes[1][clear]), v)
                soft_clear = clear[keep]
                if soft_clear.size:
                    clear = soft_clear
            if clear.size:
                # all rows at once (the same key every visit); never an emergency stop for it: a
                # vehicle braked at 8 m/s^2 in the junction at 13 m/s for this and drove on at 10
                # m/s one query later (4-lane MinD; read as 9 m/s^2 by the metric)
                keep = (keeps_leader(v, prof) & ~emergency_rows)[clear]
                if keep.any():
                    clear = clear[keep]
                elif followed_anyway is not None:
                    clear = clear[:0]       # no profile keeps the leader: car-following, as before
            if clear.size:
                c = clear[0]
                chosen_xy = prof[c]
                chosen_bodies = pb.row(c)
                chosen_boxes = (pb_boxes[0][c], pb_boxes[1][c])
                src = SOURCE_YIELD
            elif followed_anyway is not None:
                chosen_xy, chosen_bodies, chosen_boxes = followed_anyway
                src = SOURCE_FOLLOW
            else:
                hard = len(prof) - 1
                blockers = owner[:k][hit_mat[hard]]
                blockers = blockers[blockers >= 0]
                if blockers.size and promoted[v] < max_promotions and promotions < max_total_promotions:
                    first_pos = min(order.index(b) for b in blockers)
                    done[np.asarray(order[first_pos:pos], dtype=int)] = False
                    order.pop(pos)
                    order.insert(first_pos, v)
                    promoted[v] += 1
                    promotions += 1
                    pos = first_pos
                    continue
                chosen_xy = prof[hard]
                chosen_bodies = pb.row(hard)
                chosen_boxes = (pb_boxes[0][hard], pb_boxes[1][hard])
                src = SOURCE_YIELD
                unresolved[v] = True
        xy_out[v] = chosen_xy
        source[v] = src
        store.centers[k] = chosen_bodies.centers[0]
        store.radius[k] = chosen_bodies.radius[0]
        store.corners[k] = chosen_bodies.corners[0]
        store_lo[k], store_hi[k] = chosen_boxes
        store_glo[k], store_ghi[k] = chosen_boxes[0].min(axis=0), chosen_boxes[1].max(axis=0)
        owner[k] = v
        done[v] = True
        lead_hard.pop(v, None)      # its continuation as a leader is that of this commitment
        if kernel_walk is not None:
            kernel_walk.forget_leader(v)
        is_sample[k] = src == SOURCE_SAMPLE
        pos += 1
    return Resolution(xy=xy_out, source=source, unresolved=unresolved, promotions=promotions,
                      order=np.asarray(order))


@dataclass(eq=False)
class _KernelWalk:
    """``resolve``'s arrays as ``walk_kernel.walk`` takes them (in its argument order), and the
    leaders' continuations it keeps between calls; calling it walks ``order`` from ``pos`` and
    returns where it stopped. The arrays it writes (``store``, ``xy_out``, ``source``, ``done`` ...)
    are ``resolve``'s own, shared, not copies."""

    n_obs: int
    cand_xy: np.ndarray
    cand: tuple           # the candidates' bodies: centers, radius, corners, chunk bounds lo / hi
    barred: np.ndarray
    pair: np.ndarray      # (n, n): which pairs of candidates conflict
    store: tuple
    owner: np.ndarray
    is_sample: np.ndarray
    xy_out: np.ndarray
    source: np.ndarray
    unresolved: np.ndarray
    done: np.ndarray
    frames: tuple         # the paths stacked: points, cumulative lengths, each one's start row
    env: tuple            # the speed envelopes stacked: arc lengths, speeds, start rows
    coarse: tuple
    s0: np.ndarray
    v0: np.ndarray
    v_lim: np.ndarray
    holds: np.ndarray
    lengths: np.ndarray
    widths: np.ndarray
    heads0: np.ndarray
    trails: np.ndarray
    soft: tuple
    soft_on: bool
    protected: np.ndarray
    lead_of: np.ndarray
    lc: tuple             # each leader's continuation as bodies (the kernel fills them) ...
    lc_valid: np.ndarray  # ... and whether it is still the leader's
    follow_params: tuple[float, ...]
    geometry: tuple[int, ...]

    def forget_leader(self, v: int) -> None:
        self.lc_valid[v] = False

    def __call__(self, order: list[int], pos: int) -> int:
        return int(walk_kernel.walk(
            np.asarray(order, dtype=np.int64), pos, self.n_obs, self.cand_xy, self.cand, self.barred,
            self.pair, self.store, self.owner, self.is_sample, self.xy_out, self.source,
            self.unresolved, self.done, self.frames, self.env, self.coarse, self.s0, self.v0, self.v_lim,
            self.holds, self.lengths, self.widths, self.heads0, self.trails, self.soft, self.soft_on,
            self.protected, self.lead_of, self.lc, self.lc_valid, self.follow_params, self.geometry))


def _stack(rows: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Arrays of different lengths stacked along their first axis, and each one's start row
    (n + 1 of them)."""
    starts = np.zeros(len(rows) + 1, dtype=np.int64)
    starts[1:] = np.cumsum([len(r) for r in rows])
    return f64(np.concatenate(rows)), starts


def _kernel_walk(candidates, cand_bodies, cand_lo, cand_hi, barred, pair, store, owner, is_sample, xy_out,
                 source, unresolved, done, frames, envelopes, v0_mps, v_limit_mps, holds, lengths, widths,
                 heads0, trails, soft_arrays, soft_on, protected, lead_of, follow_params, geometry,
                 n_obs) -> _KernelWalk:
    """The ``_KernelWalk`` of one ``resolve``: its per-vehicle frames stacked, the absent options
    as arrays that turn them off (no hold: inf; no leader: -1)."""
    n, t = candidates.shape[:2]
    f = f64
    p_flat, p_starts = _stack([fr[0] for fr in frames])
    p_cum, _ = _stack([fr[1] for fr in frames])
    env_s, e_starts = _stack([e[0] for e in envelopes])
    env_v, _ = _stack([e[1] for e in envelopes])
    chunks = cand_lo.shape[1]
    d = cand_bodies.centers.shape[2]
    return _KernelWalk(
        n_obs=int(n_obs), cand_xy=f(candidates),
        cand=(f(cand_bodies.centers), f(cand_bodies.radius), f(cand_bodies.corners), f(cand_lo), f(cand_hi)),
        barred=np.ascontiguousarray(barred, dtype=bool), pair=pair, store=store,
        owner=owner, is_sample=is_sample, xy_out=xy_out, source=source, unresolved=unresolved, done=done,
        frames=(p_flat, p_cum, p_starts), env=(env_s, env_v, e_starts),
        coarse=walk_kernel.coarse_paths(p_flat, p_starts),
        s0=f([fr[2] for fr in frames]), v0=f(v0_mps), v_lim=f(v_limit_mps),
        holds=np.full(n, np.inf) if holds is None else f(holds), lengths=lengths, widths=widths,
        heads0=heads0, trails=trails,
        soft=soft_arrays, soft_on=bool(soft_on),
        protected=np.ascontiguousarray(protected, dtype=np.int64),
        lead_of=(np.full(n, -1, dtype=np.int64) if lead_of is None
                 else np.ascontiguousarray(lead_of, dtype=np.int64)),
        lc=zero_rows(n, t, d, chunks),
        lc_valid=np.zeros(n, dtype=bool), follow_params=tuple(float(x) for x in follow_params),
        geometry=tuple(int(x) for x in geometry))


def verify(xy: np.ndarray, heading0_rad: np.ndarray, length_m: np.ndarray, width_m: np.ndarray,
           model: FootprintModel, obstacles: Bodies | None = None) -> int:
    """Number of conflicting pairs in the whole set (vehicles and obstacles), 0 when the set is safe."""
    bodies = body_disks(xy, trajectory_headings(xy, heading0_rad, length_m), length_m, width_m,
                        model.disks_per_vehicle)
    if obstacles is not None and obstacles.n:
        bodies = Bodies.concat([bodies, obstacles])
        n = xy.shape[0]
        mask = np.ones((bodies.n, bodies.n), dtype=bool)
        mask[n:, n:] = False     # obstacle-obstacle pairs are not ours to plan
        return detect_conflicts(bodies, model, pair_mask=mask).count
    return detect_conflicts(bodies, model).count
