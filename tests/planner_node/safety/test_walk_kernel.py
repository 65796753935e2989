"""The compiled walk (``walk_kernel.walk``) inside ``fallback.resolve`` on queued and crossing
traffic with every option of the walk on: a verified set, each branch walked, the kernel handing
back what it cannot settle."""

import math

import numpy as np
import pytest

from planner_node.coordination.conflicts import (
    Bodies,
    FootprintModel,
    body_disks,
    detect_conflicts,
    trajectory_headings,
)
from planner_node.intake.paths import points_along
from planner_node.numba_cache import f64
from planner_node.safety import walk_kernel
from planner_node.safety.fallback import SOURCE_FOLLOW, SOURCE_SAMPLE, SOURCE_YIELD, FallbackProfiles, resolve
from planner_node.safety.yielding import FollowLimits, arc_lengths, project

T, DT = 64, 0.1
TT = np.arange(T) * DT


def _traffic(seed: int):
    """Queues on an east-bound and a north-bound lane towards a junction at the origin, and one
    west-bound vehicle, with samples that drive on at their speed (so queued followers run into
    their leaders and crossing vehicles into each other), a few invalid, standing obstacles."""
    rng = np.random.default_rng(seed)
    starts, heads, v0, lanes = [], [], [], []
    for lane, (direction, offset) in enumerate(((np.array([1.0, 0.0]), -1.6), (np.array([0.0, 1.0]), 1.6))):
        along = -12.0 - rng.uniform(0.0, 4.0)
        for _ in range(9):
            normal = np.array([-direction[1], direction[0]])
            starts.append(direction * along + normal * offset)
            heads.append(np.arctan2(direction[1], direction[0]))
            v0.append(rng.choice([0.0, rng.uniform(0.0, 12.0)]))
            lanes.append(lane)
            along -= 5.0 + rng.uniform(1.6, 9.0)
    starts.append(np.array([40.0, 1.6]))
    heads.append(np.pi)
    v0.append(9.0)
    lanes.append(2)
    starts, heads, v0 = np.array(starts), np.array(heads), np.array(v0)
    n = len(starts)
    unit = np.stack([np.cos(heads), np.sin(heads)], axis=1)
    speed = v0 * rng.uniform(0.6, 1.3, size=n)
    cands = starts[:, None, :] + unit[:, None, :] * (speed[:, None] * TT[None, :])[..., None]
    ref_paths = [starts[i] + unit[i] * np.arange(0.0, 160.0, 1.0)[:, None] for i in range(n)]
    ok = rng.random(n) > 0.1
    leader = np.full(n, -1)
    for i in range(n):
        same = [j for j in range(n) if lanes[j] == lanes[i] and j != i]
        ahead = [j for j in same if (starts[j] - starts[i]) @ unit[i] > 0]
        if ahead:
            leader[i] = min(ahead, key=lambda j: (starts[j] - starts[i]) @ unit[i])
    entry = np.array([max(-(s @ u) - 8.0, 0.0) for s, u in zip(starts, unit, strict=True)])
    hold = np.where(rng.random(n) < 0.2, entry - 3.0, np.inf)
    obstacle_xy = np.repeat(np.array([[[-3.0, -30.0]]]), T, axis=1)
    obstacles = body_disks(obstacle_xy, np.full((1, T), np.pi / 2), np.array([5.0]), np.array([1.8]), 3)
    paths = [c if k else r for c, k, r in zip(cands, ok, ref_paths, strict=True)]
    return dict(candidates=cands, candidate_ok=ok, paths=paths,
                v0_mps=v0, v_limit_mps=np.full(n, 13.89), heading0_rad=heads, length_m=np.full(n, 5.0),
                width_m=np.full(n, 1.8), priority_order=rng.permutation(n), model=FootprintModel(), dt_s=DT,
                profiles=FallbackProfiles(), obstacles=obstacles, ref_paths=ref_paths, follow=FollowLimits(),
                hold_m=hold, leader=leader)


def _same(a, b) -> None:
    assert np.array_equal(a.xy, b.xy)
    assert np.array_equal(a.source, b.source)
    assert np.array_equal(a.unresolved, b.unresolved)
    assert a.promotions == b.promotions
    assert np.array_equal(a.order, b.order)


def _conflicts_left(res, kw) -> int:
    """Conflicting pairs of the resolved set (with each other and with the obstacles) that involve
    no vehicle the walk reports unresolved."""
    model, n = kw["model"], len(res.xy)
    heads = trajectory_headings(res.xy, kw["heading0_rad"], kw["length_m"])
    bodies = body_disks(res.xy, heads, kw["length_m"], kw["width_m"], model.disks_per_vehicle)
    if kw["obstacles"] is not None:
        bodies = Bodies.concat([bodies, kw["obstacles"]])
    mask = np.ones((bodies.n, bodies.n), dtype=bool)
    mask[n:, n:] = False                     # obstacle-obstacle pairs are not the walk's
    found = detect_conflicts(bodies, model, pair_mask=mask)
    blamed = np.concatenate([res.unresolved, np.zeros(bodies.n - n, dtype=bool)])
    return int(np.count_nonzero(~(blamed[found.i] | blamed[found.j])))


@pytest.mark.parametrize("slow_obstacle_mps", [np.inf, 2.0])
def test_the_walk_commits_a_verified_set_through_every_branch(monkeypatch, slow_obstacle_mps):
    calls = []
    original = walk_kernel.walk

    def counting(*args):
        calls.append(args[1])
        return original(*args)

    monkeypatch.setattr(walk_kernel, "walk", counting)
    sources = set()
    for seed in range(6):
        kw = _traffic(seed)
        calls.clear()
        res = resolve(**kw, slow_obstacle_mps=slow_obstacle_mps)
        assert calls, "the compiled walk was not used"
        assert _conflicts_left(res, kw) == 0
        assert np.array_equal(np.sort(res.order), np.arange(len(res.order)))
        sources |= set(res.source.tolist())
    # both branches of the kernel and the Python loop's ladder were walked
    assert {SOURCE_SAMPLE, SOURCE_FOLLOW, SOURCE_YIELD} <= sources


def test_the_walk_without_the_options():
    kw = _traffic(3)
    for drop in ("hold_m", "leader", "obstacles"):
        changed = {**kw, drop: None}
        assert _conflicts_left(resolve(**changed), changed) == 0
    # without car-following the loop walks every vehicle, the kernel none
    assert not {SOURCE_FOLLOW} & set(resolve(**{**kw, "follow": None}).source.tolist())


def test_compiled_walk_hands_back_a_vehicle_it_cannot_settle(monkeypatch):
    # a vehicle at 12 m/s 4 m behind a standing one cannot stop behind it: the standing vehicle
    # (first in the order) is in the way of the mover's hardest stop whatever it does, so neither
    # its sample nor car-following is clear and the compiled walk hands it to the Python loop (the
    # ladder); the walk then resumes in the kernel
    stops = []
    original = walk_kernel.walk

    def recording(*args):
        stops.append(original(*args))
        return stops[-1]

    monkeypatch.setattr(walk_kernel, "walk", recording)
    path = np.stack([np.arange(-60.0, 60.0, 1.0), np.zeros(120)], axis=1)
    standing = np.repeat(np.array([[0.0, 0.0]]), T, axis=0)
    mover = np.stack([-9.0 + 12.0 * TT, np.zeros(T)], axis=1)
    kw = dict(candidates=np.stack([standing, mover]), candidate_ok=np.array([True, True]), paths=[path, path],
              v0_mps=np.array([0.0, 12.0]), v_limit_mps=np.full(2, 13.89), heading0_rad=np.zeros(2),
              length_m=np.full(2, 5.0), width_m=np.full(2, 1.8), priority_order=np.array([0, 1]),
              model=FootprintModel(), dt_s=DT, profiles=FallbackProfiles(), ref_paths=[path, path],
              follow=FollowLimits(), leader=np.array([-1, 0]))
    compiled = resolve(**kw)
    assert stops[0] == 0, "the kernel should hand the first vehicle back"
    assert len(stops) >= 2
    assert compiled.source[0] == SOURCE_YIELD


def test_reference_paths_of_different_lengths_resolve_as_paths_of_one():
    """Paths of one shape get their frames in one compiled call (``kernels.path_frames``), others
    one by one: the same frames. Shortening one straight path to 120 m, beyond anything the
    vehicle reaches in the horizon, leaves the walk's result as it was."""
    kw = _traffic(4)
    ragged = list(kw["ref_paths"])
    ragged[5] = ragged[5][:120]
    _same(resolve(**kw), resolve(**{**kw, "ref_paths": ragged}))



def test_continuation_is_the_numpy_follow_then_hardest_stop():
    """``walk_kernel.continuation`` against the numpy composition it replaced in the walk: project
    the step-``kk`` point onto the path, brake from its speed with ``hardest_stop_arcs``, place
    the rest along the path, then headings, bodies and chunk boxes."""
    from planner_node.coordination.conflicts import chunk_boxes
    from planner_node.safety.fallback import FallbackProfiles, hardest_decel_mps2, hardest_stop_arcs

    rng = np.random.default_rng(7)
    theta = np.linspace(0.0, np.pi / 2, 60)
    path = np.stack([20 * np.sin(theta), 20 * (1 - np.cos(theta))], -1)      # a 31 m quarter circle
    path = np.concatenate([path, path[-1] + np.arange(1, 30)[:, None] * np.array([0.0, 1.0])])
    cum = arc_lengths(path)
    model, profiles, kk, dt = FootprintModel(), FallbackProfiles(), 4, 0.1
    length, width, h0 = 4.8, 1.8, 0.0
    v0 = rng.uniform(0.0, 14.0, 6)
    v0[0] = 0.0                                      # one row standing
    s = np.cumsum(np.repeat(v0[:, None], T, 1) * dt, axis=1) - v0[:, None] * dt
    xy = points_along(path, s) + rng.normal(0, 0.05, (6, 1, 2))
    centers, radius, corners, lo, hi = walk_kernel.continuation(
        f64(xy), kk, f64(path), f64(cum),
        hardest_decel_mps2(profiles), dt, h0, length * 0.6, length, width,
        model.disks_per_vehicle, model.gap_m / 2, model.chunk_steps)

    out = xy.copy()
    v_re = np.hypot(*(xy[:, kk] - xy[:, kk - 1]).T) / dt
    arcs = hardest_stop_arcs(v_re, T - kk, dt, profiles)
    s_re = project(path, cum, xy[:, kk])[0]
    for r in range(len(xy)):
        pts = points_along(path, s_re[r] + arcs[r])
        out[r, kk:] = pts + (xy[r, kk] - pts[0])
    want = body_disks(out, trajectory_headings(out, np.full(6, h0), np.full(6, length)),
                      np.full(6, length), np.full(6, width), model.disks_per_vehicle)
    want_lo, want_hi = chunk_boxes(want, model)
    for got_a, want_a in ((centers, want.centers), (radius, want.radius), (corners, want.corners),
                          (lo, want_lo), (hi, want_hi)):
        np.testing.assert_allclose(got_a, want_a, rtol=0, atol=1e-9)
    as_given = body_disks(xy, trajectory_headings(xy, np.full(6, h0), np.full(6, length)),
                          np.full(6, length), np.full(6, width), model.disks_per_vehicle)
    np.testing.assert_allclose(corners[:, :kk + 1], as_given.corners[:, :kk + 1], atol=1e-12)
    # the braking part stops: the last two steps' fronts coincide for every row
    front = corners[:, :, :2].mean(axis=2)
    assert np.allclose(front[:, -1], front[:, -2], atol=1e-9)
    assert not np.allclose(front[1:, kk + 1], front[1:, kk])                      # and it moved first


def test_path_frames_and_end_arcs_are_the_walks_one_by_one_projections_to_the_bit():
    """``fallback.resolve``'s frames of every vehicle in one call: arc lengths, and the start's arc
    length (0 where the path starts exactly there); where samples end along their paths."""
    rng = np.random.default_rng(3)
    n, p = 9, 40
    s = np.arange(p, dtype=float)
    paths = np.stack([np.stack([s * math.cos(a), s * math.sin(a) + 0.02 * s ** 2 * b], axis=1)
                      for a, b in zip(rng.uniform(-3, 3, n), rng.uniform(-1, 1, n), strict=True)])
    starts = paths[:, 0] + rng.normal(0.0, 0.3, (n, 2))
    starts[2] = paths[2, 0]                       # begins exactly at its path
    cums, s0s = walk_kernel.path_frames(paths, starts)
    for v in range(n):
        cum = arc_lengths(paths[v])
        assert cums[v].tobytes() == cum.tobytes()
        want = 0.0 if v == 2 else float(project(paths[v], cum, starts[v][None])[0][0])
        assert s0s[v] == want
    ends = paths[:, 25] + rng.normal(0.0, 0.5, (n, 2))
    rows = np.array([1, 4, 8], dtype=np.int64)
    got = walk_kernel.end_arcs(paths, cums, rows, ends)
    assert got.tolist() == [float(project(paths[v], cums[v], ends[v][None])[0][0]) for v in rows]
