"""Conflict-based search over a batched low-level planner (MMD-style CBS, Algorithm 1 of the seed).

A node holds one trajectory per vehicle, the disk constraints of every vehicle, and the conflicts of
its trajectory set. Expanding a node turns conflicts into constraints b_ij = (c_ij, rho_ij,
[h - dh, h + dh']) (eq. 22, with a longer tail dh' after the conflict step) on the affected
vehicle and re-samples, under the updated constraint set and warm-started from the parent's
trajectory, every vehicle that got a new constraint, in ONE batched low-level call:

- child A: every conflict is given to its lower-priority vehicle (the one further from the junction
  exit) - the bulk of the resolution, all conflicts at once;
- child B: the same, except that the EARLIEST conflict is given to the higher-priority vehicle
  (CBS's binary branch on the first conflict); its extra rows ride in the same batched call.

A constraint becomes one disk per step of its window, each centred on the other vehicle's body
centre at that step, radius rho = (half-diagonal of the other's body) + clearance + margin + half
the constrained vehicle's width, so the constrained vehicle's front (the point the sampler moves)
keeps the clearance from the other body. The open list is ordered by (number of conflicts, depth);
the search stops at a conflict-free node, when the wall-clock budget would be exceeded by another
expansion (as long as the last one took; before the first, ``expansion_estimate_s``: what
expansions took in earlier queries, so a budget too short for one expansion starts none instead
of overrunning by a whole one), or after ``max_expansions``; it returns the best node found.
With ``budget_s = inf`` only ``max_expansions`` bounds it, so the same inputs give the same
result on any machine. Whatever conflicts remain go to the fallback (``planner_node.safety.fallback``),
which is safe by construction.
"""

from __future__ import annotations

import heapq
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from planner_node.coordination.conflicts import (
    Conflicts,
    FootprintModel,
    body_disks,
    detect_conflicts,
    trajectory_headings,
)

# sample(rows, disks_per_row, warm_xy (m, T, 2), seed) -> (m, T, 2)
SampleFn = Callable[[np.ndarray, list[np.ndarray], np.ndarray, int], np.ndarray]
DetectFn = Callable[[np.ndarray], Conflicts]


@dataclass(frozen=True)
class CbsSettings:
    budget_s: float = 0.25
    max_expansions: int = 32
    window_steps: int = 3            # dh: steps before the conflict step
    window_after_steps: int = 10     # steps after it (a follower must stay back for a while)
    max_disks_per_vehicle: int = 32
    branch_first_conflict: bool = True

    def __post_init__(self) -> None:
        if not self.budget_s > 0:
            raise ValueError(f"CBS budget must be > 0 s, got {self.budget_s}")
        if self.max_expansions < 0 or self.window_steps < 0 or self.max_disks_per_vehicle < 1:
            raise ValueError("max_expansions and window_steps must be >= 0, max_disks_per_vehicle >= 1")


@dataclass(eq=False)
class CbsNode:
    xy: np.ndarray                               # (n, T, 2)
    constraints: dict[int, np.ndarray]           # vehicle index -> (k, 5) disks
    conflicts: Conflicts
    depth: int = 0

    @property
    def n_conflicts(self) -> int:
        return self.conflicts.count


@dataclass(frozen=True, eq=False)
class CbsResult:
    best: CbsNode
    root_conflicts: int
    expansions: int
    low_level_rows: int
    low_level_calls: int
    budget_exceeded: bool                        # the time or expansion budget ran out with conflicts left
    elapsed_s: float
    constrained_vehicles: tuple[int, ...] = field(default_factory=tuple)
    expansion_s: tuple[float, ...] = field(default_factory=tuple)   # how long each expansion took

    @property
    def solved(self) -> bool:
        return self.best.n_conflicts == 0


def constraint_disks(conflicts: Conflicts, rows: np.ndarray, yielder_is_i: np.ndarray, xy: np.ndarray,
                     body_center: np.ndarray, rho: np.ndarray, window_steps: int, window_after_steps: int
                     ) -> dict[int, list[np.ndarray]]:
    """Per constrained vehicle, the new disks (k, 5) for conflicts ``rows``: for each conflict at
    step h, where the yielder a must keep rho[a, b] from the other vehicle b's body centre at each
    step of [h - window_steps, h + window_after_steps] (within 1..T-1). A vehicle's disks follow
    the order of ``rows`` (one array per vehicle, in the order the vehicles first yield).

    ``body_center`` (n, T, 2) body centres of every vehicle; ``rho`` (n, n) radius when row-vehicle
    yields to column-vehicle. Vectorised: CBS asks for every conflict of a node twice an expansion.
    """
    rows = np.asarray(rows, dtype=np.int64)
    yi = np.asarray(yielder_is_i, dtype=bool)
    if rows.shape != yi.shape:
        raise ValueError(f"one yielder flag per conflict row: {rows.shape} rows, {yi.shape} flags")
    if rows.size == 0:
        return {}
    t = xy.shape[1]
    ci, cj = conflicts.i[rows].astype(np.int64), conflicts.j[rows].astype(np.int64)
    h = conflicts.step[rows].astype(np.int64)
    a, b = np.where(yi, ci, cj), np.where(yi, cj, ci)
    lo = np.maximum(1, h - window_steps)
    n = np.maximum(np.minimum(t - 1, h + window_after_steps) - lo + 1, 0)
    of = np.repeat(np.arange(rows.size), n)                       # disk -> its conflict
    steps = lo[of] + np.arange(of.size) - np.repeat(np.cumsum(n) - n, n)
    fs = steps.astype(float)
    disks = np.column_stack([body_center[b[of], steps, 0], body_center[b[of], steps, 1],
                             rho[a[of], b[of]], fs, fs])
    by_a = np.argsort(a[of], kind="stable")                       # grouped, each in row order
    disks, owners = disks[by_a], a[of][by_a]
    vehicles, first = np.unique(a, return_index=True)
    lo_i = np.searchsorted(owners, vehicles, side="left")
    hi_i = np.searchsorted(owners, vehicles, side="right")
    return {int(vehicles[k]): [disks[lo_i[k]:hi_i[k]]] for k in np.argsort(first, kind="stable")}


def search(root_xy: np.ndarray, priority_key: np.ndarray, sample: SampleFn, detect: DetectFn,
           body_center_fn: Callable[[np.ndarray], np.ndarray], rho: np.ndarray,
           settings: CbsSettings, *, clock: Callable[[], float] = time.perf_counter,
           start_time: float | None = None, expansion_estimate_s: float = 0.0) -> CbsResult:
    """Run CBS from the unconstrained root trajectories; see the module docstring.

    ``expansion_estimate_s``: the expected duration of an expansion before this search has timed
    one (0: start the first whenever the budget is not spent yet)."""
    if not (expansion_estimate_s >= 0 and np.isfinite(expansion_estimate_s)):
        raise ValueError(f"expansion_estimate_s must be finite and >= 0, got {expansion_estimate_s!r}")
    t0 = clock() if start_time is None else start_time
    root = CbsNode(xy=np.asarray(root_xy, dtype=float), constraints={}, conflicts=detect(root_xy))
    best = root
    open_list: list[tuple[int, int, int, CbsNode]] = [(root.n_conflicts, 0, 0, root)]
    counter = 1
    expansions = 0
    rows_total = 0
    calls = 0
    budget_exceeded = False
    last_expansion_s = float(expansion_estimate_s)
    durations: list[float] = []
    constrained: set[int] = set()
    while open_list:
        _, _, _, node = heapq.heappop(open_list)
        if node.n_conflicts < best.n_conflicts:
            best = node
        if node.n_conflicts == 0:
            best = node
            break
        if expansions >= settings.max_expansions:
            budget_exceeded = True       # the expansion budget ran out with conflicts left
            break
        now = clock()
        if now - t0 + last_expansion_s > settings.budget_s:
            budget_exceeded = True
            break
        c = node.conflicts
        pk_i, pk_j = priority_key[c.i], priority_key[c.j]
        # the vehicle further from its junction exit yields; ties: the larger index
        yield_i = (pk_i > pk_j) | ((pk_i == pk_j) & (c.i > c.j))
        centers = body_center_fn(node.xy)
        cons_a = _merge(node.constraints,
                        constraint_disks(c, np.arange(c.count), yield_i, node.xy, centers, rho,
                                         settings.window_steps, settings.window_after_steps),
                        settings.max_disks_per_vehicle)
        rows = sorted(v for v in cons_a if v not in node.constraints
                      or not _same(cons_a[v], node.constraints[v]))
        # (child, vehicle, disks)
        jobs: list[tuple[int, int, np.ndarray]] = [(0, v, cons_a[v]) for v in rows]
        cons_b = None
        if settings.branch_first_conflict and c.count:
            flipped = yield_i.copy()
            flipped[0] = ~flipped[0]
            cons_b = _merge(node.constraints,
                            constraint_disks(c, np.arange(c.count), flipped, node.xy, centers, rho,
                                             settings.window_steps, settings.window_after_steps),
                        settings.max_disks_per_vehicle)
            for v in (int(c.i[0]), int(c.j[0])):
                if v in cons_b and not _same(cons_b[v], cons_a.get(v, np.zeros((0, 5)))):
                    jobs.append((1, v, cons_b[v]))
        if not jobs:
            break
        t_exp = clock()
        rows_arr = np.asarray([v for _, v, _ in jobs], dtype=int)
        samples = sample(rows_arr, [d for _, _, d in jobs], node.xy[rows_arr], counter)
        calls += 1
        rows_total += len(jobs)
        constrained.update(int(v) for v in rows_arr)
        xy_a = node.xy.copy()
        for (child, v, _), traj in zip(jobs, samples, strict=True):
            if child == 0:
                xy_a[v] = traj
        kids = [(xy_a, cons_a)]
        if cons_b is not None:
            xy_b = xy_a.copy()
            for v in (int(c.i[0]), int(c.j[0])):
                if v not in cons_b or (v in node.constraints and _same(cons_b[v], node.constraints[v])):
                    xy_b[v] = node.xy[v]         # B leaves this vehicle as in the parent
            for (child, v, _), traj in zip(jobs, samples, strict=True):
                if child == 1:
                    xy_b[v] = traj
            kids.append((xy_b, cons_b))
        for xy_k, cons_k in kids:
            child = CbsNode(xy=xy_k, constraints=cons_k, conflicts=detect(xy_k), depth=node.depth + 1)
            heapq.heappush(open_list, (child.n_conflicts, child.depth, counter, child))
            counter += 1
            if child.n_conflicts < best.n_conflicts:
                best = child
        expansions += 1
        last_expansion_s = clock() - t_exp
        durations.append(last_expansion_s)
    return CbsResult(
        best=best, root_conflicts=root.n_conflicts, expansions=expansions, low_level_rows=rows_total,
        low_level_calls=calls, budget_exceeded=budget_exceeded, elapsed_s=clock() - t0,
        constrained_vehicles=tuple(sorted(constrained)), expansion_s=tuple(durations),
    )


def search_bodies(root_xy: np.ndarray, priority_key: np.ndarray, sample: SampleFn, heading0_rad: np.ndarray,
                  length_m: np.ndarray, width_m: np.ndarray, footprint: FootprintModel,
                  settings: CbsSettings, *, clock: Callable[[], float] = time.perf_counter) -> CbsResult:
    """``search`` over vehicle bodies (front-bumper trajectories, start headings, lengths, widths):
    conflicts are those of ``detect_conflicts`` on their tractrix-headed bodies, and a constraint's
    disks are centred on the other vehicle's body centre with radius (half-diagonal of the other's
    body) + the footprint gap + half the constrained vehicle's width (the module docstring)."""
    def detect(xy: np.ndarray) -> Conflicts:
        heads = trajectory_headings(xy, heading0_rad, length_m)
        bodies = body_disks(xy, heads, length_m, width_m, footprint.disks_per_vehicle)
        return detect_conflicts(bodies, footprint)

    def centers(xy: np.ndarray) -> np.ndarray:
        h = trajectory_headings(xy, heading0_rad, length_m)
        return xy - np.stack([np.cos(h), np.sin(h)], axis=-1) * (length_m / 2)[:, None, None]

    half_diag = np.hypot(length_m / 2, width_m / 2)
    rho = half_diag[None, :] + footprint.gap_m + width_m[:, None] / 2
    return search(root_xy, priority_key, sample, detect, centers, rho, settings, clock=clock)


def _merge(base: dict[int, np.ndarray], new: dict[int, list[np.ndarray]], cap: int) -> dict[int, np.ndarray]:
    out = dict(base)
    for v, parts in new.items():
        merged = np.concatenate([out[v], *parts]) if v in out else np.concatenate(parts)
        out[v] = merged[-cap:]
    return out


def _same(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and bool(np.array_equal(a, b))
