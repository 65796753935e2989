import dataclasses
import itertools

import numpy as np
import pytest

from planner_node.confirmation import ConfirmationSettings, MapIndex, confirm
from planner_node.phases import PhaseScheduler, PhaseSettings, compatibility, maximal_phases
from planner_node.reservation import Reservations, ReservationSettings, ZoneTable
from tests.planner_node.planner_doubles import crossing_map, snapshot, south, west


def _zone_in(n, conflicts):
    """A zone_in matrix with a zone on movement i w.r.t. j for each (i, j) given (one way only)."""
    z = np.full((n, n), np.inf)
    for i, j in conflicts:
        z[i, j] = 1.0
    return z


def test_compatibility_is_symmetric_and_a_zone_either_way_conflicts():
    compat = compatibility(_zone_in(3, [(0, 1)]))
    assert compat.tolist() == [[True, False, True], [False, True, True], [True, True, True]]
    with pytest.raises(ValueError, match="square"):
        compatibility(np.zeros((2, 3)))


def test_a_ring_of_four_conflicts_gives_the_two_opposite_pairs():
    # the four left turns of a four-leg junction: each conflicts with its two neighbours
    ring = [(0, 1), (1, 2), (2, 3), (3, 0)]
    assert maximal_phases(compatibility(_zone_in(4, ring))) == (frozenset({0, 2}), frozenset({1, 3}))


def _brute_force_maximal(compat):
    n = len(compat)
    cliques = [set(c) for r in range(1, n + 1) for c in itertools.combinations(range(n), r)
               if all(compat[i, j] for i, j in itertools.combinations(c, 2))]
    return {frozenset(c) for c in cliques if not any(c < d for d in cliques)}


def test_maximal_phases_match_brute_force_on_random_conflict_graphs():
    rng = np.random.default_rng(5)
    for _ in range(40):
        n = int(rng.integers(1, 9))
        pairs = [(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < 0.35]
        compat = compatibility(_zone_in(n, pairs))
        phases = maximal_phases(compat)
        assert set(phases) == _brute_force_maximal(compat)
        assert len(set(phases)) == len(phases)


def _scheduler(**settings):
    # movements 0 and 1 conflict; 2 crosses nothing: phases {0, 2} and {1, 2}
    phases = maximal_phases(compatibility(_zone_in(3, [(0, 1)])))
    assert phases == (frozenset({0, 2}), frozenset({1, 2}))
    return PhaseScheduler(phases, 3, PhaseSettings(**settings))


def _run(sched, now_s, demand, wait=(0.0, 0.0, 0.0)):
    return sched.update(now_s, np.array(demand, dtype=float), np.array(wait, dtype=float)).tolist()


def test_no_phase_before_demand_then_the_phase_of_the_demand():
    sched = _scheduler()
    assert _run(sched, 0.0, [0, 0, 0]) == [False, False, False]
    assert _run(sched, 0.4, [0, 2, 0]) == [False, True, True]
    assert sched.switches == 0


def test_gap_out_after_the_minimum_green_and_max_out_after_the_maximum():
    sched = _scheduler(min_green_s=4.0, max_green_s=20.0)
    _run(sched, 0.0, [3, 0, 0])
    # the other movement has demand, but the minimum green holds
    assert _run(sched, 2.0, [0, 1, 0]) == [True, False, True]
    # minimum green over and no demand left on the active phase: gap-out
    assert _run(sched, 4.0, [0, 1, 0]) == [False, True, True]
    assert sched.switches == 1
    # both keep demand: the active phase stays until the maximum green, then the other gets its turn
    assert _run(sched, 23.6, [5, 1, 0]) == [False, True, True]
    assert _run(sched, 24.0, [5, 1, 0]) == [True, False, True]
    assert sched.switches == 2
    assert sched.preemptions == 0


def test_a_phase_stays_while_nobody_outside_it_waits():
    sched = _scheduler(max_green_s=10.0)
    _run(sched, 0.0, [1, 0, 0])
    for now in (5.0, 50.0, 500.0):
        assert _run(sched, now, [1, 0, 4]) == [True, False, True]     # 2 is in both phases
    assert sched.switches == 0


def test_with_preemption_a_vehicle_waiting_too_long_gets_its_phase_before_the_maximum_green():
    sched = _scheduler(min_green_s=4.0, max_green_s=40.0, max_wait_s=30.0, starving_preempts=True)
    _run(sched, 0.0, [4, 1, 0])
    assert _run(sched, 10.0, [4, 1, 0], wait=[0.0, 29.0, 0.0]) == [True, False, True]
    assert _run(sched, 10.4, [4, 1, 0], wait=[0.0, 30.0, 0.0]) == [False, True, True]
    assert (sched.switches, sched.preemptions) == (1, 1)


def test_without_preemption_a_starving_vehicle_waits_for_the_active_phase_to_max_out():
    sched = _scheduler(min_green_s=4.0, max_green_s=40.0, max_wait_s=30.0, starving_preempts=False)
    _run(sched, 0.0, [4, 1, 0])
    assert _run(sched, 10.4, [4, 1, 0], wait=[0.0, 30.0, 0.0]) == [True, False, True]
    assert _run(sched, 39.6, [4, 1, 0], wait=[0.0, 59.2, 0.0]) == [True, False, True]
    # at max-out the starving movement is served although the active phase has more demand
    assert _run(sched, 40.0, [9, 1, 0], wait=[0.0, 59.6, 0.0]) == [False, True, True]
    assert (sched.switches, sched.preemptions) == (1, 0)


def test_without_preemption_a_starving_vehicle_is_served_at_gap_out():
    sched = _scheduler(min_green_s=4.0, max_green_s=40.0, max_wait_s=30.0, starving_preempts=False)
    _run(sched, 0.0, [4, 1, 0])
    assert _run(sched, 10.0, [4, 1, 0], wait=[0.0, 30.0, 0.0]) == [True, False, True]
    assert _run(sched, 10.4, [0, 1, 0], wait=[0.0, 30.4, 0.0]) == [False, True, True]
    assert (sched.switches, sched.preemptions) == (1, 0)


def test_the_setting_changes_nothing_until_the_first_preemption():
    # what lets a run with 0 phase_preemptions stand for both settings: fed the same demand and
    # waits, the two schedulers allow the same movements at every query up to the first
    # preemption, and differ at it
    phases = maximal_phases(compatibility(_zone_in(4, [(0, 1), (1, 2), (0, 2)])))
    rng = np.random.default_rng(7)
    reached = diverged = 0
    for _ in range(40):
        a = PhaseScheduler(phases, 4, PhaseSettings(max_wait_s=12.0, starving_preempts=True))
        b = PhaseScheduler(phases, 4, PhaseSettings(max_wait_s=12.0, starving_preempts=False))
        wait = np.zeros(4)
        for k in range(300):
            demand = (rng.random(4) < 0.95) * rng.integers(1, 4, 4).astype(float)
            allowed_a = a.update(k * 0.4, demand, wait)
            allowed_b = b.update(k * 0.4, demand, wait)
            if a.preemptions:
                reached += 1
                diverged += int((allowed_a != allowed_b).any())
                break
            assert (allowed_a == allowed_b).all()
            wait = np.where(allowed_a | (demand == 0), 0.0, wait + 0.4)
    assert reached >= 10 and diverged == reached     # preemptions are reached, each changes the outcome


@pytest.mark.parametrize(("preempts", "from_crossing"), [(True, False), (False, False), (False, True)])
def test_the_busier_phase_is_chosen_and_every_movement_is_served_within_a_bound(preempts, from_crossing):
    # three mutually conflicting movements and one compatible with all: 3 phases
    phases = maximal_phases(compatibility(_zone_in(4, [(0, 1), (1, 2), (0, 2)])))
    assert len(phases) == 3
    s = PhaseSettings(min_green_s=4.0, max_green_s=20.0, starving_preempts=preempts,
                      green_from_crossing=from_crossing)
    sched = PhaseScheduler(phases, 4, s)
    never = np.zeros(4, dtype=bool)        # nobody crosses: the clearance bound starts every green
    sched.update(0.0, np.array([1.0, 5.0, 2.0, 0.0]), np.zeros(4), never)
    assert sched.allowed().tolist() == [False, True, False, True]      # the most demand first
    # with demand everywhere, all the time (each movement's wait: since it was last allowed), the
    # two busiest phases would alternate for ever; the wait bound serves the third in time
    last = np.zeros(4)
    longest = np.zeros(4)
    for k in range(1, 600):
        now = k * 0.4
        wait = now - last
        allowed = sched.update(now, np.array([3.0, 3.0, 3.0, 1.0]), wait, never)
        longest = np.maximum(longest, np.where(allowed, wait, 0.0))
        last = np.where(allowed, now, last)
    assert (longest > 0).all()
    bound = s.max_wait_s + (s.min_green_s if preempts else s.max_green_s) + 0.4
    if from_crossing:
        bound += s.max_clearance_s
    assert longest.max() <= bound + 1e-9


def test_from_crossing_the_maximum_green_counts_from_the_first_vehicle_past_the_line():
    sched = _scheduler(min_green_s=4.0, max_green_s=20.0, green_from_crossing=True, max_clearance_s=10.0)
    none = [False, False, False]

    def run(now_s, demand, crossing):
        return sched.update(now_s, np.array(demand, dtype=float), np.zeros(3),
                            np.array(crossing, dtype=bool)).tolist()

    assert run(0.0, [3, 2, 0], none) == [True, False, True]
    assert sched.green_from_s is None                       # 0 has no vehicle past its line yet
    assert run(6.0, [3, 2, 0], [False, True, False]) == [True, False, True]    # 1 does not count
    assert run(6.4, [3, 2, 0], [True, False, False]) == [True, False, True]
    assert sched.green_from_s == 6.4
    # 20 s from the switch would have ended it; 20 s from 6.4 s does
    assert run(20.0, [3, 2, 0], [True, False, False]) == [True, False, True]
    assert run(26.0, [3, 2, 0], [True, False, False]) == [True, False, True]
    assert run(26.4, [3, 2, 0], [True, False, False]) == [False, True, True]
    # the next phase's movement never crosses: the clearance bound starts its green 10 s on
    assert sched.green_from_s is None
    assert run(36.0, [3, 2, 0], none) == [False, True, True] and sched.green_from_s is None
    assert run(36.4, [3, 2, 0], none) == [False, True, True] and sched.green_from_s == 36.4
    assert run(56.4, [3, 2, 0], none) == [True, False, True]
    # gap-out is unchanged: no demand left on the active phase after the minimum green
    assert run(60.8, [0, 2, 0], none) == [False, True, True]
    assert sched.switches == 3


def test_from_crossing_only_the_newly_served_movements_with_demand_are_waited_for():
    phases = maximal_phases(compatibility(_zone_in(4, [(0, 3), (1, 2)])))     # {0,1} {0,2} {1,3} {2,3}
    sched = PhaseScheduler(phases, 4, PhaseSettings(min_green_s=4.0, max_green_s=20.0,
                                                    green_from_crossing=True))
    sched.update(0.0, np.array([3.0, 1.0, 0.0, 0.0]), np.zeros(4), np.zeros(4, dtype=bool))
    sched.update(0.4, np.array([3.0, 1.0, 0.0, 0.0]), np.zeros(4), np.array([True, True, False, False]))
    assert sched.green_from_s == 0.4
    # at max-out {0,2} follows {0,1}: 0 keeps flowing, so only 2 is waited for
    demand = np.array([3.0, 0.0, 1.0, 0.0])
    allowed = sched.update(20.4, demand, np.zeros(4), np.array([True, False, False, False]))
    assert allowed.tolist() == [True, False, True, False] and sched.green_from_s is None
    sched.update(20.8, demand, np.zeros(4), np.array([True, False, False, False]))
    assert sched.green_from_s is None
    sched.update(21.2, demand, np.zeros(4), np.array([True, False, True, False]))
    assert sched.green_from_s == 21.2
    with pytest.raises(ValueError, match="crossing"):
        sched.update(21.6, demand, np.zeros(4))
    with pytest.raises(ValueError, match="crossing must have shape"):
        sched.update(21.6, demand, np.zeros(4), np.zeros(3, dtype=bool))


def test_scheduler_input_is_checked():
    sched = _scheduler()
    with pytest.raises(ValueError, match="shape"):
        sched.update(0.0, np.zeros(2), np.zeros(3))
    with pytest.raises(ValueError, match="finite"):
        sched.update(float("nan"), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="cover every movement"):
        PhaseScheduler((frozenset({0}),), 2)
    with pytest.raises(ValueError, match="min_green_s"):
        PhaseSettings(min_green_s=30.0, max_green_s=20.0)
    with pytest.raises(ValueError, match="max_wait_s"):
        PhaseSettings(max_wait_s=0.0)
    with pytest.raises(ValueError, match="max_clearance_s"):
        PhaseSettings(max_clearance_s=float("inf"))


def test_the_clock_going_back_restarts_the_green_instead_of_ending_it():
    sched = _scheduler(min_green_s=4.0)
    _run(sched, 100.0, [1, 0, 0])
    assert _run(sched, 1.0, [0, 1, 0]) == [True, False, True]      # a replay restarted: green starts again
    assert _run(sched, 5.0, [0, 1, 0]) == [False, True, True]


# --- the reservations with phases (the crossing map: west->east and south->north conflict) -----

@pytest.fixture
def index():
    return MapIndex(crossing_map())


def _tasks(index, *vehicles):
    return confirm(snapshot(*vehicles), index, ConfirmationSettings()).tasks


def _res(index, **settings):
    table = ZoneTable(index, ReservationSettings())
    phases = maximal_phases(compatibility(table.zone_in))
    assert len(phases) == 2                         # one phase per movement
    return Reservations(table, PhaseScheduler(phases, len(table.movements), PhaseSettings(**settings)))


def test_phases_need_the_query_time(index):
    res = _res(index)
    with pytest.raises(ValueError, match="now_s"):
        res.update(_tasks(index, west("a", -20.0)))


def test_only_the_active_phase_is_admitted_the_other_holds_at_its_stop_line(index):
    res = _res(index)
    sn, we = 0, 1
    # both arrive, b (south) is busier: two vehicles queued; a can still stop
    tasks = _tasks(index, west("a", -14.0, speed=6.0), south("b", -9.5, speed=0.0),
                   south("c", -17.0, speed=0.0))
    view = res.update(tasks, now_s=0.0)
    ids = [t.state.id for t in tasks]
    rank = dict(zip(ids, view.rank, strict=True))
    assert res.table.movements[sn].lanes[0] == "s_0" and view.phase >= 0
    assert rank["b"] >= 0 and rank["c"] >= 0 and rank["a"] == -1
    hold_a = view.hold_m[ids.index("a")]
    assert hold_a == pytest.approx(res.table.stop_u_m[we] - (-14.0 + 5.0), abs=0.05)
    assert view.forced_now == 0 and res.forced == 0


def test_a_vehicle_that_can_no_longer_stop_is_admitted_anyway_and_counted(index):
    res = _res(index)
    _ = res.update(_tasks(index, south("b", -9.5, speed=0.0)), now_s=0.0)       # south's phase
    # a at 13 m/s, 8 m before its stop line: it cannot stop at 6 m/s^2 (14 m)
    table = res.table
    front_x = -5.0 + table.stop_u_m[1] - 8.0
    view = res.update(_tasks(index, west("a", front_x, speed=13.0), south("b", -9.5, speed=0.0)), now_s=0.4)
    assert view.rank[0] >= 0 and view.forced_now == 1 and res.forced == 1


def test_admissions_of_the_ended_phase_are_withdrawn_where_the_vehicle_can_still_stop(index):
    res = _res(index, min_green_s=1.0, max_green_s=2.0)
    # west's phase first: a and its follower are admitted
    tasks = _tasks(index, west("a", -14.0, speed=4.0), west("f", -21.0, speed=4.0))
    view = res.update(tasks, now_s=0.0)
    assert (view.rank >= 0).all()
    # south arrives and waits; after the maximum green the phase changes: a and f can still stop
    # comfortably, their admissions are withdrawn and they hold at the stop line again
    vehicles = (west("a", -14.0, speed=4.0), west("f", -21.0, speed=4.0), south("b", -9.5, speed=0.0))
    view = res.update(_tasks(index, *vehicles), now_s=1.0)
    assert view.rank[2] == -1
    view = res.update(_tasks(index, *vehicles), now_s=2.4)
    assert view.revoked_now == 2 and res.revoked == 2
    assert list(view.rank[:2]) == [-1, -1] and view.rank[2] >= 0
    assert np.isfinite(view.hold_m[:2]).all()


def test_a_vehicle_past_its_stop_line_keeps_its_admission_when_the_phase_ends(index):
    res = _res(index, min_green_s=1.0, max_green_s=2.0)
    table = res.table
    inside_x = -5.0 + table.stop_u_m[1] + 1.0                  # 1 m into its first zone
    a = dataclasses.replace(west("a", inside_x, speed=3.0), lane_id=":c_0_0")
    assert len(_tasks(index, a)) == 1
    res.update(_tasks(index, a), now_s=0.0)
    vehicles = (a, south("b", -9.5, speed=0.0))
    res.update(_tasks(index, *vehicles), now_s=1.0)
    view = res.update(_tasks(index, *vehicles), now_s=2.4)
    assert view.revoked_now == 0 and view.rank[0] >= 0
    # b, admitted under its new phase, holds before its zone with a until a has cleared it
    assert view.rank[1] > view.rank[0] and np.isfinite(view.hold_m[1])


def test_by_default_a_starving_movement_waits_for_the_phase_to_end():
    from planner_node.config import PlannerConfig

    assert PhaseSettings().starving_preempts is False
    assert PlannerConfig().phase_settings().starving_preempts is False
