import dataclasses

import numpy as np
import pytest

from planner_node.confirmation import ConfirmationSettings, MapIndex, confirm
from planner_node.fallback import HOLD_TOLERANCE_M
from planner_node.reservation import Reservations, ReservationSettings, ZoneTable
from tests.planner_node.planner_doubles import apart_map, crossing_map, snapshot, south, west


@pytest.fixture
def index():
    return MapIndex(crossing_map())


def _on(state, lane_id, route_index=0):
    return dataclasses.replace(state, lane_id=lane_id, route_index=route_index)


def _tasks(index, *vehicles):
    return confirm(snapshot(*vehicles), index, ConfirmationSettings()).tasks


def test_zone_table_finds_the_crossing_on_both_movements(index):
    table = ZoneTable(index, ReservationSettings())
    lanes = [m.lanes for m in table.movements]
    assert lanes == [("s_0", ":c_1_0", "n_0"), ("w_0", ":c_0_0", "e_0")]
    sn, we = 0, 1
    # west->east crosses the northbound lane at x = 1.6 (6.6 m into the box): a 5 x 1.8 m body
    # comes within 1.65 m of the northbound bodies from front x = 1.6 - 0.9 - 1.65 = -0.95 on
    # (u = 4.05; the zone is widened by one 1 m sample) until its rear is 1.65 m past x = 2.5
    assert table.zone_in[we, sn] == pytest.approx(4.05, abs=1.05)
    assert table.zone_out[we, sn] == pytest.approx(4.05 + 5 + 5.1 + 1, abs=1.1)
    assert table.zone_in[sn, we] < table.zone_in[we, sn]       # the crossing is nearer its entry
    assert np.isinf(table.zone_in[sn, sn]) and np.isinf(table.zone_in[we, we])
    # the stop line is before the first zone, and standing there is in nobody's way
    assert table.stop_u_m[we] == pytest.approx(table.zone_in[we, sn] - 0.5)
    assert table.clear_u_m[we] >= table.zone_out[we, sn]


def test_movement_for_lane_chains(index):
    table = ZoneTable(index, ReservationSettings())
    assert table.movement_for(("w_0", ":c_0_0", "e_0")) == 1
    assert table.movement_for((":c_0_0", "e_0")) == 1       # already inside the junction
    assert table.movement_for(("e_0",)) is None              # past it
    assert table.movement_for(("w_0", "e_0")) is None        # no junction-internal lane


def test_first_come_first_served_and_the_later_vehicle_holds_before_its_zone(index):
    res = Reservations(ZoneTable(index, ReservationSettings()))
    # b reaches its stop line first (its crossing is nearer its entry), a a little later
    tasks = _tasks(index, west("a", -12.0, speed=8.0), south("b", -10.0, speed=8.0))
    view = res.update(tasks)
    ids = [t.state.id for t in tasks]
    rank = dict(zip(ids, view.rank, strict=True))
    hold = dict(zip(ids, view.hold_m, strict=True))
    assert rank["b"] == 0 and rank["a"] == 1
    assert np.isinf(hold["b"])                               # nobody before it
    table = res.table
    expected = table.zone_in[1, 0] - 0.5 - (-12.0 + 5.0)     # a's line, from a's front
    assert hold["a"] == pytest.approx(expected, abs=0.05)
    # b inside but not past the zone: a still holds; the order of admission is kept across queries
    tasks = _tasks(index, west("a", -7.5, speed=2.0), _on(south("b", 3.0, speed=10.0), ":c_1_0"))
    view = res.update(tasks)
    assert list(view.rank) == [1, 0] and np.isfinite(view.hold_m[0]) and np.isinf(view.hold_m[1])
    # once b has cleared the zone (and left the junction) a may go, and b is forgotten
    tasks = _tasks(index, west("a", -7.5, speed=2.0), _on(south("b", 16.0, speed=10.0), "n_0", 1))
    assert len(tasks) == 2
    view = res.update(tasks)
    assert list(view.rank) == [1, -1] and np.isinf(view.hold_m).all()
    assert "b" not in res._admitted


def test_vehicles_not_admitted_hold_at_their_stop_line_and_followers_wait_for_leaders(index):
    res = Reservations(ZoneTable(index, ReservationSettings()))
    tasks = _tasks(index, west("far", -80.0, speed=10.0), west("lead", -60.0, speed=0.0))
    view = res.update(tasks)
    assert (view.rank == -1).all()
    line = res.table.stop_u_m[1]
    assert view.hold_m[1] == pytest.approx(line - (-60.0 + 5.0), abs=0.05)
    # the leader waits close to its line: admitted, with the vehicle queued right behind it (its
    # platoon), not with one further back; never a follower before its leader
    tasks = _tasks(index, west("lead", -4.0, speed=0.0), west("next", -11.0, speed=0.0),
                   west("back", -30.0, speed=0.0))
    view = res.update(tasks)
    assert list(view.rank) == [0, 1, -1]
    res = Reservations(ZoneTable(index, ReservationSettings()))
    tasks = _tasks(index, west("lead", -30.0, speed=0.0), west("next", -60.0, speed=13.0))
    view = res.update(tasks)     # "next" could no longer stop comfortably, but its leader waits
    assert list(view.rank) == [-1, -1]


def test_restart_admits_the_vehicles_inside_furthest_first_and_forgets_departed_ones(index):
    res = Reservations(ZoneTable(index, ReservationSettings()))
    tasks = _tasks(index, _on(south("in1", -2.0, speed=3.0), ":c_1_0"),
                   _on(south("in2", 3.0, speed=3.0), ":c_1_0"))
    view = res.update(tasks)
    assert list(view.rank) == [1, 0]
    tasks = _tasks(index, _on(south("in1", -1.0, speed=3.0), ":c_1_0"))
    view = res.update(tasks)
    assert list(view.rank) == [1] and "in2" not in res._admitted


def test_a_vehicle_past_its_hold_line_holds_where_it_stands_not_further_on(index):
    # hold lines are measured from the vehicle's front every query; with the hold clipped at 0 a
    # vehicle past its line could take a sample ending HOLD_TOLERANCE_M ahead, and so creep on by
    # that much every query (session 28: into the zone of a platoon crossing, then a gridlock)
    res = Reservations(ZoneTable(index, ReservationSettings()))
    res.update(_tasks(index, west("a", -12.0, speed=8.0), south("b", -10.0, speed=8.0)))
    line = res.table.zone_in[1, 0] - 0.5            # a's hold line for b's zone (u)
    b_inside = _on(south("b", 3.0, speed=10.0), ":c_1_0")
    for past in (0.02, 0.3):
        a = _on(west("a", line + past - 5.0, speed=0.0), ":c_0_0")
        view = res.update(_tasks(index, a, b_inside))
        assert list(view.rank) == [1, 0]
        assert view.hold_m[0] == pytest.approx(max(-past, -HOLD_TOLERANCE_M))
        # the walk lets a sample end at most HOLD_TOLERANCE_M past the hold: never further than
        # that past the line, however long a waits (clipped at 0: past + tolerance on, every query)
        u_a = line + past
        assert u_a + view.hold_m[0] + HOLD_TOLERANCE_M <= max(u_a, line + HOLD_TOLERANCE_M) + 1e-9
    view = res.update(_tasks(index, _on(west("a", line - 1.0 - 5.0, speed=0.0), ":c_0_0"), b_inside))
    assert view.hold_m[0] == pytest.approx(1.0, abs=0.05)   # before its line: the line itself


def test_a_hold_the_vehicle_can_no_longer_make_is_dropped(index):
    res = Reservations(ZoneTable(index, ReservationSettings()))
    tasks = _tasks(index, south("b", -10.0, speed=8.0), west("a", -6.0, speed=13.0))
    view = res.update(tasks)
    a = [t.state.id for t in tasks].index("a")
    # a is a few metres from its zone at 13 m/s: 13^2 / (2 * 6) = 14 m > its line: no hold
    assert view.rank[a] >= 0 and np.isinf(view.hold_m[a])


def test_settings_validate():
    with pytest.raises(ValueError, match="spacing_m"):
        ReservationSettings(spacing_m=0.0)
    with pytest.raises(ValueError, match="hold_margin_m"):
        ReservationSettings(hold_margin_m=-1.0)
    assert dataclasses.replace(ReservationSettings(), gap_m=2.0).gap_m == 2.0


def test_a_platoon_follower_moves_up_behind_its_leader_and_the_crossing_vehicle_holds_for_it(index):
    res = Reservations(ZoneTable(index, ReservationSettings()))
    lead, b = west("lead", -3.0, speed=0.0), south("b", -7.5, speed=0.0)

    def ranks(view, tasks):
        return {tk.state.id: int(r) for tk, r in zip(tasks, view.rank, strict=True)}

    tasks = _tasks(index, lead, b, west("f", -18.0, speed=8.0))     # f 15 m behind: not its platoon
    res.update(tasks)
    tasks = _tasks(index, lead, b, west("f", -18.0, speed=8.0))
    view = res.update(tasks)
    assert ranks(view, tasks) == {"lead": 0, "b": 1, "f": 2}
    tasks = _tasks(index, lead, b, west("f", -12.0, speed=2.0))     # closed up to 9 m
    view = res.update(tasks)
    r = ranks(view, tasks)
    assert r["lead"] < r["f"] < r["b"]
    assert np.isfinite(view.hold_m[1])                             # b holds (for lead and f)
    # each vehicle is passed this way at most platoon_max times
    assert res._passed == {"b": 1}


@pytest.mark.parametrize("enter_clear", [False, True])
def test_enter_clear_holds_an_admitted_vehicle_at_its_stop_line_until_every_zone_ahead_is_clear(index,
                                                                                               enter_clear):
    table = ZoneTable(index, ReservationSettings(enter_clear=enter_clear))
    sn, we = 0, 1
    # pretend the west-east movement crossed another movement 6 m before its zone with the
    # northbound one: its stop line lies before that first zone
    table.stop_u_m[we] = table.zone_in[we, sn] - 6.0
    res = Reservations(table)
    tasks = _tasks(index, west("a", -14.0, speed=8.0), south("b", -10.0, speed=8.0))
    view = res.update(tasks)
    by_id = {t.state.id: k for k, t in enumerate(tasks)}
    a, b = by_id["a"], by_id["b"]
    assert 0 <= view.rank[b] < view.rank[a]          # both admitted, b first: a waits for b's crossing
    a_u = table.movements[we].progress_m(np.array([tasks[a].state.x_m, tasks[a].state.y_m]))
    zone_line = table.zone_in[we, sn] - 0.5
    if enter_clear:
        # not into the junction while b's zone ahead is uncleared: a waits at its stop line,
        # outside every zone, instead of advancing to its zone with b
        assert view.hold_m[a] == pytest.approx(table.stop_u_m[we] - a_u, abs=0.05)
    else:
        assert view.hold_m[a] == pytest.approx(zone_line - a_u, abs=0.05)


def test_crosses_nothing_marks_the_movements_without_a_conflict_zone(index):
    table = ZoneTable(index, ReservationSettings())
    # both movements of the crossing map cross each other; -1 (past the junction) is no movement
    assert table.crosses_nothing(np.array([-1, 0, 1])).tolist() == [False, False, False]
    # two opposite straights 10 m apart cross nothing: neither has a stop line
    free = ZoneTable(MapIndex(apart_map()), ReservationSettings())
    assert len(free.movements) == 2 and np.isinf(free.stop_u_m).all()
    assert free.crosses_nothing(np.array([0, 1, -1])).tolist() == [True, True, False]
