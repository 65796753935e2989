import numpy as np

from planner_node.cbs import CbsSettings, search
from planner_node.conflicts import FootprintModel, body_disks, detect_conflicts, trajectory_headings
from planner_node.fallback import points_along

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
