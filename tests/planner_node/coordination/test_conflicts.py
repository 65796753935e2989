import numpy as np
import pytest

from planner_node.coordination.conflict_kernels import SHRINK_ROUNDING_M
from planner_node.coordination.conflicts import (
    TRAIL_FRACTION,
    FootprintModel,
    body_disks,
    conflicts_against,
    detect_conflicts,
    rect_gap,
    trajectory_headings,
)

T = 64
TT = np.arange(T) * 0.1


def _bodies(xy, heading0):
    xy = np.asarray(xy, dtype=float)
    n = xy.shape[0]
    heads = trajectory_headings(xy, np.asarray(heading0, float))
    return body_disks(xy, heads, np.full(n, 5.0), np.full(n, 1.8))


def _line(x0, y0, vx, vy):
    return np.stack([x0 + vx * TT, y0 + vy * TT], axis=1)


def outline_gap(front_a, head_a, front_b, head_b, length=5.0, width=1.8):
    """Brute-force distance between two oriented rectangles (sampled boundary points)."""
    def outline(front, head):
        u = np.array([np.cos(head), np.sin(head)])
        nrm = np.array([-u[1], u[0]])
        s = np.linspace(0, 1, 60)
        pts = []
        for a in s:
            pts.append(front - a * length * u + width / 2 * nrm)
            pts.append(front - a * length * u - width / 2 * nrm)
            pts.append(front - length * u + (a - 0.5) * width * nrm)
            pts.append(front + (a - 0.5) * width * nrm)
        return np.array(pts)
    pa, pb = outline(front_a, head_a), outline(front_b, head_b)
    return np.sqrt(((pa[:, None] - pb[None]) ** 2).sum(-1)).min()


def test_headings_follow_motion_and_hold_when_standing():
    xy = np.array([[[0, 0], [1, 0], [1, 1], [1, 1]], [[0, 0], [0, 0], [0, 0], [0, 0]]], dtype=float)
    h = trajectory_headings(xy, np.array([0.3, 1.2]))
    assert h[0].tolist() == pytest.approx([0.3, 0.0, np.pi / 2, np.pi / 2])
    assert h[1].tolist() == pytest.approx([1.2] * 4)


def test_crossing_vehicles_conflict_and_separated_ones_do_not():
    model = FootprintModel()
    a = _line(-30, 0, 10, 0)
    b = _line(0, -30, 0, 10)          # reaches the origin at the same time
    c = _line(0, -80, 0, 10)          # 5 s later: long gone
    found = detect_conflicts(_bodies([a, b, c], [0, np.pi / 2, np.pi / 2]), model)
    assert found.count == 1
    assert (found.i[0], found.j[0]) == (0, 1)
    assert 20 <= found.step[0] <= 32


def test_disk_threshold_is_conservative_against_true_rectangle_gap():
    """Whenever the disk test says 'no conflict', the true rectangle gap is >= the clearance."""
    model = FootprintModel(margin_m=0.0)
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(300):
        fa, fb = rng.uniform(-6, 6, 2), rng.uniform(-6, 6, 2)
        ha, hb = rng.uniform(-np.pi, np.pi, 2)
        xy = np.stack([np.repeat(fa[None], 2, 0), np.repeat(fb[None], 2, 0)])
        bodies = body_disks(xy, np.array([[ha, ha], [hb, hb]]), np.full(2, 5.0), np.full(2, 1.8))
        d = np.sqrt(((bodies.centers[0, 0][:, None] - bodies.centers[1, 0][None]) ** 2).sum(-1)).min()
        if d >= bodies.radius.sum() + model.clearance_m:
            checked += 1
            assert outline_gap(fa, ha, fb, hb) >= model.clearance_m - 0.05
    assert checked > 20


def test_queue_at_sumo_min_gap_is_not_a_conflict_but_closing_in_is():
    model = FootprintModel()
    lead = _line(0, 0, 0, 0)
    follower = _line(-7.5, 0, 0, 0)   # 2.5 m bumper-to-bumper gap, both standing
    assert detect_conflicts(_bodies([lead, follower], [0, 0]), model).count == 0
    closing = _line(-7.5, 0, 1.0, 0)
    assert detect_conflicts(_bodies([lead, closing], [0, 0]), model).count == 1


def test_pairs_already_too_close_only_conflict_when_getting_closer():
    model = FootprintModel()
    lead = _line(0, 0, 0, 0)
    stuck = _line(-6.0, 0, 0, 0)      # 1 m gap now: cannot be undone, stays put
    assert detect_conflicts(_bodies([lead, stuck], [0, 0]), model).count == 0
    leaving = _line(0, 0, 2.0, 0)     # the leader drives off: the gap only grows
    assert detect_conflicts(_bodies([leaving, stuck], [0, 0]), model).count == 0
    creeping = _line(-6.0, 0, 0.5, 0)
    assert detect_conflicts(_bodies([lead, creeping], [0, 0]), model).count == 1


def test_many_vehicles_match_brute_force():
    model = FootprintModel()
    rng = np.random.default_rng(0)
    n = 60
    start = rng.uniform(-60, 60, (n, 2))
    hd = rng.uniform(-np.pi, np.pi, n)
    v = rng.uniform(0, 13, n)
    unit = np.stack([np.cos(hd), np.sin(hd)], -1)[:, None]
    xy = start[:, None] + (v[:, None, None] * TT[None, :, None]) * unit
    bodies = _bodies(xy, hd)
    found = detect_conflicts(bodies, model)
    brute = set()
    for i in range(n):
        for j in range(i + 1, n):
            d = rect_gap(bodies.corners[i], bodies.corners[j])       # every step, no broad phase
            getting_closer = (d < d[0] - model.tolerance_m) | (
                (d < model.floor_m) & (d < d[0] - SHRINK_ROUNDING_M))
            bad = (d < model.gap_m) & getting_closer
            bad[0] = False
            if bad.any():
                brute.add((i, j, int(np.argmax(bad))))
    assert found.count > 0
    assert set(zip(found.i.tolist(), found.j.tolist(), found.step.tolist(), strict=True)) == brute
    mat = conflicts_against(bodies, bodies, model)
    assert {(i, j) for i, j, _ in brute} <= {(i, j) for i, j in zip(*np.nonzero(mat), strict=True) if i < j}



def test_exact_rectangle_gap_matches_sampled_outlines():
    from matplotlib.path import Path as MplPath

    rng = np.random.default_rng(5)
    checked = 0
    for _ in range(80):
        fa, fb = rng.uniform(-7, 7, 2), rng.uniform(-7, 7, 2)
        ha, hb = rng.uniform(-np.pi, np.pi, 2)
        bodies = body_disks(np.stack([fa[None], fb[None]]), np.array([[ha], [hb]]), np.full(2, 5.0),
                            np.full(2, 1.8))
        ca, cb = bodies.corners[0, 0], bodies.corners[1, 0]
        exact = rect_gap(ca, cb)
        overlap = (MplPath(ca).contains_points(cb).any() or MplPath(cb).contains_points(ca).any()
                   or outline_gap(fa, ha, fb, hb) < 0.02)
        if overlap:
            assert exact < 0.05
        else:
            checked += 1
            assert exact == pytest.approx(outline_gap(fa, ha, fb, hb), abs=0.05)
    assert checked > 20


def test_side_by_side_on_adjacent_lanes_is_not_a_conflict():
    model = FootprintModel()
    a = _line(-30, -1.75, 10, 0)
    b = _line(-32, -5.25, 10.5, 0)     # 3.5 m lanes: 1.7 m between the bodies while passing
    assert detect_conflicts(_bodies([a, b], [0, 0]), model).count == 0
    c = _line(-45, -4.0, 13.0, 0)      # 2.25 m lanes: 0.45 m apart once it catches up
    assert detect_conflicts(_bodies([a, c], [0, 0]), model).count == 1


def test_gap_allowance_does_not_ratchet_below_the_clearance():
    """A pair starting 1.51 m apart that creeps to 1.495 m shrinks by less than the tolerance, but
    below the 1.5 m clearance: a conflict (else each query could take another 2 cm)."""
    model = FootprintModel()
    lead = _line(0, 0, 0, 0)
    start_gap = 1.51
    follower_far = _line(-5.0 - start_gap, 0, 0, 0)
    assert detect_conflicts(_bodies([lead, follower_far], [0, 0]), model).count == 0
    creep = np.stack([np.full(T, -5.0 - start_gap) + np.linspace(0, 0.015, T), np.zeros(T)], axis=1)
    assert detect_conflicts(_bodies([lead, creep], [0, 0]), model).count == 1
    # above the clearance the margin keeps its small allowance
    roomy = 1.58
    creep_roomy = np.stack([np.full(T, -5.0 - roomy) + np.linspace(0, 0.015, T), np.zeros(T)], axis=1)
    assert detect_conflicts(_bodies([lead, creep_roomy], [0, 0]), model).count == 0


def test_tractrix_headings_turn_the_body_by_the_lateral_offset_over_the_length():
    # a creeping vehicle whose front drifts 1 cm sideways per step: its rear stays put
    xy = np.stack([np.arange(4) * 0.01, np.arange(4) * 0.01], axis=1)[None]
    h = trajectory_headings(xy, np.array([0.0]), np.array([5.0]))
    assert abs(h[0, 1]) < 0.01 / (5.0 * TRAIL_FRACTION) * 1.01   # about e / (0.6 L), not atan(e / step)
    assert h[0, 1] > 0
    # following a straight line, the tractrix is the line's direction
    line = np.stack([np.arange(10) * 1.0, np.arange(10) * 1.0], axis=1)[None]
    h = trajectory_headings(line, np.array([np.pi / 4]), np.array([5.0]))
    assert np.allclose(h, np.pi / 4)
    # batch and single-row paths agree
    rng = np.random.default_rng(0)
    xy = np.cumsum(rng.normal(size=(6, 64, 2)) * 0.3 + [0.5, 0.1], axis=1)
    h0 = rng.normal(size=6)
    batch = trajectory_headings(xy, h0, np.full(6, 5.0))
    single = np.stack([trajectory_headings(xy[i:i + 1], h0[i:i + 1], np.full(1, 5.0))[0] for i in range(6)])
    assert np.allclose(batch, single, atol=1e-12)


@pytest.mark.parametrize("compiled", [False, True])
def test_a_creeping_follower_cannot_ratchet_to_the_clearance(compiled):
    """From inside the margin a follower may close up to the floor (the clearance + 1 cm), never
    past it; below the floor any shrink beyond float rounding conflicts, so query after query of
    creeping cannot wear the gap down to the 1.5 m the metric counts (with 1 mm of rounding and the floor
    at the clearance it wore down to 1.45 m)."""
    model = FootprintModel()
    assert model.floor_m == pytest.approx(model.clearance_m + 0.01)
    lead = _line(0, 0, 0, 0)

    def conflicts(gap_m, creep_m):
        x0 = -5.0 - gap_m
        follower = np.stack([x0 + np.minimum(TT / TT[-1], 1.0) * creep_m, np.zeros(T)], axis=1)
        bodies = _bodies([lead, follower], [0, 0])
        if compiled:
            return bool(conflicts_against(bodies, bodies, model)[0, 1])
        return detect_conflicts(bodies, model).count > 0

    assert not conflicts(1.55, 0.02)              # inside the margin: may close in by the tolerance
    assert conflicts(1.55, 0.03)                  # not by more
    assert not conflicts(1.52, 0.0099)            # ends just above the floor: allowed
    assert conflicts(1.52, 0.0105)                # would end below it
    assert not conflicts(1.5005, 0.0)             # a jam below the floor may stay as it is
    assert conflicts(1.5005, 0.0005)              # and may not close in by half a millimetre
