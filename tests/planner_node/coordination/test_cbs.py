import numpy as np
import pytest

from planner_node.coordination.cbs import CbsSettings, constraint_disks, search
from planner_node.coordination.conflicts import (
    Conflicts,
    FootprintModel,
    body_disks,
    detect_conflicts,
    trajectory_headings,
)
from planner_node.safety.fallback import points_along

T, DT = 64, 0.1
TT = np.arange(T) * DT
MODEL = FootprintModel()


class Crossing:
    """Two (or more) vehicles on straight paths; the sampler slows a row down to respect its disks."""

    def __init__(self, starts, headings, speeds):
        self.starts = np.asarray(starts, float)
        self.heading0 = np.asarray(headings, float)
        self.speeds = np.asarray(speeds, float)
        self.calls = []

    def path(self, v):
        u = np.array([np.cos(self.heading0[v]), np.sin(self.heading0[v])])
        return np.stack([self.starts[v], self.starts[v] + 300 * u])

    def traj(self, v, scale):
        return points_along(self.path(v), self.speeds[v] * scale * TT)

    def root(self):
        return np.stack([self.traj(v, 1.0) for v in range(len(self.starts))])

    def sample(self, rows, disks, warm, seed):
        self.calls.append(len(rows))
        out = []
        for v, dk in zip(rows, disks, strict=True):
            for scale in np.linspace(1.0, 0.0, 21):
                pts = self.traj(v, scale)
                if all(np.hypot(*(pts[int(a):int(b) + 1] - (cx, cy)).T).min() >= r for cx, cy, r, a, b in dk):
                    break
            out.append(pts)
        return np.stack(out)

    def detect(self, xy):
        n = xy.shape[0]
        bodies = body_disks(xy, trajectory_headings(xy, self.heading0), np.full(n, 5.0), np.full(n, 1.8))
        return detect_conflicts(bodies, MODEL)

    def centers(self, xy):
        h = trajectory_headings(xy, self.heading0)
        return xy - 2.5 * np.stack([np.cos(h), np.sin(h)], -1)

    def rho(self):
        n = len(self.starts)
        return np.full((n, n), np.hypot(2.5, 0.9) + MODEL.gap_m + 0.9)


def test_cbs_resolves_a_crossing_conflict_by_constraining_the_lower_priority_vehicle():
    w = Crossing([(-30, -1.6), (1.6, -32)], [0.0, np.pi / 2], [10.0, 10.0])
    root = w.root()
    assert w.detect(root).count == 1
    res = search(root, np.array([10.0, 20.0]), w.sample, w.detect, w.centers, w.rho(),
                 CbsSettings(budget_s=5.0))
    assert res.solved
    assert res.root_conflicts == 1
    assert res.expansions >= 1
    # vehicle 0 has priority: it keeps its trajectory; vehicle 1 was re-sampled under constraints
    assert np.array_equal(res.best.xy[0], root[0])
    assert 1 in res.best.constraints and 0 not in res.best.constraints
    assert res.best.xy[1, -1, 1] < root[1, -1, 1]
    # one batched call per expansion (child B's rows ride along)
    assert len(w.calls) == res.low_level_calls == res.expansions


def test_cbs_batches_many_conflicts_into_one_call_per_expansion():
    # four north-bound vehicles each crossing one east-bound vehicle
    starts = [(-30, -1.6 + 20 * k) for k in range(4)] + [(1.6 + 0, -32 + 20 * k) for k in range(4)]
    heads = [0.0] * 4 + [np.pi / 2] * 4
    w = Crossing(starts, heads, [10.0] * 8)
    root = w.root()
    found = w.detect(root).count
    assert found >= 2
    res = search(root, np.array([1.0] * 4 + [2.0] * 4), w.sample, w.detect, w.centers, w.rho(),
                 CbsSettings(budget_s=5.0))
    assert res.solved
    assert max(w.calls) >= 2        # several vehicles re-sampled in one call


def test_budget_stops_the_search_and_returns_the_best_node():
    w = Crossing([(-30, -1.6), (1.6, -32)], [0.0, np.pi / 2], [10.0, 10.0])
    ticks = iter(np.arange(0, 100, 1.0))
    res = search(w.root(), np.array([10.0, 20.0]), w.sample, w.detect, w.centers, w.rho(),
                 CbsSettings(budget_s=0.5), clock=lambda: next(ticks))
    assert res.budget_exceeded
    assert res.expansions == 0
    assert res.best.n_conflicts == 1


def test_an_expansion_the_budget_cannot_fit_is_not_started():
    # the clock moves 0.1 s per reading; 1 s of budget: the search would start an expansion, but
    # earlier expansions took 2 s, so it starts none and hands the root's conflicts on
    def world():
        return Crossing([(-30, -1.6), (1.6, -32)], [0.0, np.pi / 2], [10.0, 10.0])

    def run(estimate_s):
        w = world()
        ticks = iter(np.arange(0, 100, 0.1))
        res = search(w.root(), np.array([10.0, 20.0]), w.sample, w.detect, w.centers, w.rho(),
                     CbsSettings(budget_s=1.0), clock=lambda: next(ticks), expansion_estimate_s=estimate_s)
        return res, w

    res, w = run(2.0)
    assert res.expansions == 0 and res.budget_exceeded and w.calls == []
    assert res.best.n_conflicts == 1 and res.expansion_s == ()
    res, w = run(0.0)       # no estimate: the same budget starts the expansion that solves it
    assert res.solved and res.expansions == len(res.expansion_s) == len(w.calls) >= 1
    assert all(d > 0 for d in res.expansion_s)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf")])
def test_expansion_estimate_must_be_finite_and_not_negative(bad):
    w = Crossing([(-30, -1.6), (1.6, -32)], [0.0, np.pi / 2], [10.0, 10.0])
    with pytest.raises(ValueError, match="expansion_estimate_s"):
        search(w.root(), np.array([10.0, 20.0]), w.sample, w.detect, w.centers, w.rho(),
               CbsSettings(budget_s=1.0), expansion_estimate_s=bad)


def _constraint_disks_loop(conflicts, rows, yielder_is_i, xy, body_center, rho, window_steps,
                           window_after_steps):
    """The per-conflict loop ``constraint_disks`` replaced (the reference)."""
    t = xy.shape[1]
    out = {}
    for r, yi in zip(rows, yielder_is_i, strict=True):
        i, j, h = int(conflicts.i[r]), int(conflicts.j[r]), int(conflicts.step[r])
        a, b = (i, j) if yi else (j, i)
        steps = np.arange(max(1, h - window_steps), min(t - 1, h + window_after_steps) + 1)
        out.setdefault(a, []).append(np.column_stack([
            body_center[b, steps, 0], body_center[b, steps, 1], np.full(steps.size, rho[a, b]),
            steps.astype(float), steps.astype(float)]))
    return {a: np.concatenate(parts) for a, parts in out.items()}


@pytest.mark.parametrize("seed", range(6))
def test_constraint_disks_are_the_per_conflict_loops(seed):
    """Each vehicle's disks, their order, and the order of the vehicles, to the bit; the windows
    clipped at both ends of the horizon, a vehicle yielding in several conflicts."""
    rng = np.random.default_rng(seed)
    n, t, m = 9, 64, int(rng.integers(1, 40))
    i = rng.integers(0, n - 1, m)
    j = np.minimum(i + rng.integers(1, n, m), n - 1)
    step = rng.choice([0, 1, 2, 3, 30, 61, 62, 63], m)      # 0 with no window after: no disks
    c = Conflicts(i, j, step, np.zeros(m), np.zeros((m, 2)), np.zeros((m, 2)))
    xy = rng.normal(size=(n, t, 2))
    centers = rng.normal(size=(n, t, 2)) * 30
    rho = rng.uniform(1, 3, (n, n))
    rows = rng.permutation(m)
    yi = rng.random(m) < 0.5
    for window, after in ((6, 3), (0, 0), (80, 80)):
        got = constraint_disks(c, rows, yi, xy, centers, rho, window, after)
        want = _constraint_disks_loop(c, rows, yi, xy, centers, rho, window, after)
        assert list(got) == list(want)
        for v, parts in got.items():
            assert np.concatenate(parts).tobytes() == want[v].tobytes()
    assert constraint_disks(c, rows[:0], yi[:0], xy, centers, rho, 6, 3) == {}
    with pytest.raises(ValueError, match="one yielder flag per conflict"):
        constraint_disks(c, rows, yi[:-1], xy, centers, rho, 6, 3)
