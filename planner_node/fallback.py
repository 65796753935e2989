"""Safe-by-construction fallback and the final verification of a whole plan set.

``resolve(...)`` walks the vehicles in priority order (``priority_order``: index 0 goes first) and
commits one trajectory per vehicle so that each committed trajectory is conflict-free against
everything committed before it (and against fixed obstacles: vehicles that could not be planned,
predicted at constant velocity). A vehicle keeps its diffusion sample when that sample is valid and
clear; otherwise it yields: it follows its path (its sample's geometry when usable, else its
reference path) with the gentlest speed profile from ``profiles`` that is clear. Stopping profiles
end at rest inside the horizon, so a yielding vehicle never ends the horizon moving towards the
conflict it avoids. When even the hardest stop is not clear (something will hit the vehicle from
behind or it is already standing in another's way), the vehicle is promoted in front of the
vehicles it conflicts with and the walk resumes from there, so those vehicles yield to it; after
``max_promotions`` the hardest stop is kept and the pair is reported unresolved.

By construction the committed set is pairwise conflict-free except for reported unresolved pairs;
``verify`` re-checks the whole set with ``detect_conflicts`` independently of the walk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner_node.conflicts import (
    Bodies,
    FootprintModel,
    body_disks,
    chunk_boxes,
    conflicts_against,
    conflicts_against_boxes,
    detect_conflicts,
    trajectory_headings,
)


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
SOURCE_YIELD = 1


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


def points_along(path_xy: np.ndarray, s_m: np.ndarray) -> np.ndarray:
    """Positions at arc lengths s (any shape) along a polyline; held at the end (never extrapolated back)."""
    path = np.asarray(path_xy, dtype=float)
    seg = np.hypot(*np.diff(path, axis=0).T)
    keep = np.concatenate([[True], seg > 1e-6])
    path = path[keep]
    if len(path) < 2:
        return np.broadcast_to(path[0], (*np.shape(s_m), 2)).copy()
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(path, axis=0).T))])
    s = np.asarray(s_m, dtype=float)
    flat = s.reshape(-1)
    idx = np.clip(np.searchsorted(cum, flat, side="right") - 1, 0, len(path) - 2)
    u = (flat - cum[idx]) / (cum[idx + 1] - cum[idx])
    last = len(path) - 2
    u = np.where(idx == last, u, np.clip(u, 0.0, 1.0))   # straight extrapolation only past the end
    u = np.maximum(u, 0.0)
    pts = path[idx] + u[:, None] * (path[idx + 1] - path[idx])
    return pts.reshape((*s.shape, 2))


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
            max_total_promotions: int = 12) -> Resolution:
    n, t = candidates.shape[:2]
    d = model.disks_per_vehicle
    cand_bodies = body_disks(candidates, trajectory_headings(candidates, heading0_rad), length_m, width_m, d)
    n_obs = 0 if obstacles is None else obstacles.n
    # committed storage: obstacles first, then vehicles in commit order
    store = Bodies.empty_like(cand_bodies, n_obs + n)
    cand_lo, cand_hi = chunk_boxes(cand_bodies, model)
    store_lo = np.zeros((n_obs + n, *cand_lo.shape[1:]))
    store_hi = np.zeros_like(store_lo)
    if n_obs:
        store_lo[:n_obs], store_hi[:n_obs] = chunk_boxes(obstacles, model)
    if n_obs:
        store.centers[:n_obs] = obstacles.centers
        store.radius[:n_obs] = obstacles.radius
        store.corners[:n_obs] = obstacles.corners
    owner = np.full(n_obs + n, -1)            # vehicle index of each committed row (-1 = obstacle)
    xy_out = np.array(candidates, dtype=float)
    source = np.full(n, SOURCE_SAMPLE)
    unresolved = np.zeros(n, dtype=bool)
    promoted = np.zeros(n, dtype=int)
    order = list(np.asarray(priority_order, dtype=int))
    start_xy = candidates[:, 0]
    # candidate-vs-candidate and candidate-vs-obstacle conflicts, computed once for the whole walk
    ok_idx = np.nonzero(candidate_ok)[0]
    pair = np.zeros((n, n), dtype=bool)
    if ok_idx.size >= 2:
        found = detect_conflicts(cand_bodies.take(ok_idx), model)
        pair[ok_idx[found.i], ok_idx[found.j]] = True
        pair[ok_idx[found.j], ok_idx[found.i]] = True
    vs_obs = (conflicts_against(cand_bodies, obstacles, model).any(axis=1) if n_obs
              else np.zeros(n, dtype=bool))
    is_sample = np.zeros(n_obs + n, dtype=bool)     # committed row holds its vehicle's own candidate
    pos = 0
    promotions = 0
    while pos < len(order):
        v = order[pos]
        k = n_obs + pos
        committed = store.head(k)
        committed_boxes = (store_lo[:k], store_hi[:k])
        chosen_xy = None
        chosen_bodies = None
        if candidate_ok[v] and not vs_obs[v]:
            single = cand_bodies.take(v)
            rows = np.arange(n_obs, k)
            sample_rows = rows[is_sample[n_obs:k]]
            yield_rows = rows[~is_sample[n_obs:k]]
            clear = not pair[v, owner[sample_rows]].any()
            if clear and yield_rows.size:
                # only yielded rows whose whole-horizon box meets v's can matter
                glo, ghi = cand_lo[v].min(axis=0), cand_hi[v].max(axis=0)
                near = ((store_lo[yield_rows].min(axis=1) <= ghi).all(axis=1)
                        & (store_hi[yield_rows].max(axis=1) >= glo).all(axis=1))
                yield_rows = yield_rows[near]
            if clear and yield_rows.size:
                clear = not conflicts_against_boxes(
                    single, (cand_lo[v:v + 1], cand_hi[v:v + 1]), store.take(yield_rows),
                    (store_lo[yield_rows], store_hi[yield_rows]), model).any()
            if clear:
                chosen_xy, chosen_bodies, src = candidates[v], single, SOURCE_SAMPLE
                chosen_boxes = (cand_lo[v], cand_hi[v])
        if chosen_xy is None:
            path = paths[v]
            s, _ = speed_profiles(v0_mps[v], v_limit_mps[v], t, dt_s, profiles)
            prof = points_along(path, s)
            prof += (start_xy[v] - prof[:, :1])            # start exactly at the current position
            pb = body_disks(prof, trajectory_headings(prof, np.full(len(prof), heading0_rad[v])),
                            np.full(len(prof), length_m[v]), np.full(len(prof), width_m[v]), d)
            pb_boxes = chunk_boxes(pb, model)
            hit_mat = conflicts_against_boxes(pb, pb_boxes, committed, committed_boxes, model)
            clear = np.nonzero(~hit_mat.any(axis=1))[0]
            if clear.size:
                c = clear[0]
                chosen_xy = prof[c]
                chosen_bodies = pb.take(c)
                chosen_boxes = (pb_boxes[0][c], pb_boxes[1][c])
                src = SOURCE_YIELD
            else:
                hard = len(prof) - 1
                blockers = owner[:k][hit_mat[hard]]
                blockers = blockers[blockers >= 0]
                if blockers.size and promoted[v] < max_promotions and promotions < max_total_promotions:
                    first_pos = min(order.index(b) for b in blockers)
                    order.pop(pos)
                    order.insert(first_pos, v)
                    promoted[v] += 1
                    promotions += 1
                    pos = first_pos
                    continue
                chosen_xy = prof[hard]
                chosen_bodies = pb.take(hard)
                chosen_boxes = (pb_boxes[0][hard], pb_boxes[1][hard])
                src = SOURCE_YIELD
                unresolved[v] = True
        xy_out[v] = chosen_xy
        source[v] = src
        store.centers[k] = chosen_bodies.centers[0]
        store.radius[k] = chosen_bodies.radius[0]
        store.corners[k] = chosen_bodies.corners[0]
        store_lo[k], store_hi[k] = chosen_boxes
        owner[k] = v
        is_sample[k] = src == SOURCE_SAMPLE
        pos += 1
    return Resolution(xy=xy_out, source=source, unresolved=unresolved, promotions=promotions,
                      order=np.asarray(order))


def verify(xy: np.ndarray, heading0_rad: np.ndarray, length_m: np.ndarray, width_m: np.ndarray,
           model: FootprintModel, obstacles: Bodies | None = None) -> int:
    """Number of conflicting pairs in the whole set (vehicles and obstacles), 0 when the set is safe."""
    bodies = body_disks(xy, trajectory_headings(xy, heading0_rad), length_m, width_m, model.disks_per_vehicle)
    if obstacles is not None and obstacles.n:
        bodies = Bodies.concat([bodies, obstacles])
        n = xy.shape[0]
        mask = np.ones((bodies.n, bodies.n), dtype=bool)
        mask[n:, n:] = False     # obstacle-obstacle pairs are not ours to plan
        return detect_conflicts(bodies, model, pair_mask=mask).count
    return detect_conflicts(bodies, model).count
