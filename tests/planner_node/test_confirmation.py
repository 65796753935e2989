import dataclasses
import math

import numpy as np
import pytest

from planner_node.confirmation import (
    EXCLUDE_BAD_ROUTE,
    EXCLUDE_DUPLICATE,
    EXCLUDE_NO_PATH,
    EXCLUDE_NON_FINITE,
    EXCLUDE_OFF_LANE,
    EXCLUDE_OFF_MAP,
    EXCLUDE_UNKNOWN_LANE,
    ConfirmationSettings,
    MapIndex,
    confirm,
    priority_key,
)
from tests.planner_node.planner_doubles import crossing_map, snapshot, south, west


def _confirm(*args):
    c = confirm(*args)
    return c.tasks, c.excluded, c.released


def test_valid_vehicles_get_paths_goals_and_priorities():
    index = MapIndex(crossing_map())
    snap = snapshot(west("a", -40.0), south("b", -20.0))
    tasks, excluded, _ = _confirm(snap, index, ConfirmationSettings())
    assert excluded == []
    a, b = tasks
    assert a.path_xy_m[0].tolist() == [-40.0, -1.6]
    assert np.allclose(a.path_xy_m[:, 1], -1.6)
    assert a.destination_xy_m.tolist() == pytest.approx([100.0, -1.6])
    assert -40 < a.goal_xy_m[0] <= 100
    # first come first served at the junction entry, minus the comfortable stopping distance
    assert b.priority_key_m < a.priority_key_m
    assert b.along_m == pytest.approx(15.0) and a.along_m == pytest.approx(35.0)
    assert b.priority_key_m == pytest.approx(15.0 - 10.0**2 / 6.0)


def test_each_bad_state_is_excluded_with_its_reason_and_others_are_planned():
    good = west("ok", -40.0)
    bad = [
        dataclasses.replace(west("nan", -30.0), x_m=math.nan),
        dataclasses.replace(west("lane", -30.0), lane_id="nope"),
        dataclasses.replace(west("far", -30.0), x_m=5000.0),
        dataclasses.replace(west("side", -30.0), y_m=-12.0),
        dataclasses.replace(west("route", -30.0), route_edges=()),
        dataclasses.replace(west("nopath", -30.0), route_edges=("w", "n")),
        west("ok", -60.0),
    ]
    tasks, excluded, _ = _confirm(snapshot(good, *bad), MapIndex(crossing_map()), ConfirmationSettings())
    assert [t.state.id for t in tasks] == ["ok"]
    assert {(e.vehicle_id, e.reason) for e in excluded} == {
        ("nan", EXCLUDE_NON_FINITE), ("lane", EXCLUDE_UNKNOWN_LANE), ("far", EXCLUDE_OFF_MAP),
        ("side", EXCLUDE_OFF_LANE), ("route", EXCLUDE_BAD_ROUTE), ("nopath", EXCLUDE_NO_PATH),
        ("ok", EXCLUDE_DUPLICATE),
    }


def test_vehicle_inside_the_junction_and_on_exit_lane():
    inside = dataclasses.replace(west("j", 0.0), lane_id=":c_0_0")
    out = dataclasses.replace(west("x", 30.0), lane_id="e_0", route_index=1)
    imap = MapIndex(crossing_map())
    tasks, excluded, released = _confirm(snapshot(inside, out), imap, ConfirmationSettings())
    assert excluded == []
    (j,) = tasks
    assert j.along_m == pytest.approx(-5.0)      # 5 m inside the junction
    # inside the junction: before every vehicle outside it, the furthest in first
    assert j.priority_key_m == pytest.approx(-5.0 - 1.0e4)
    assert priority_key(-5.0, 10.0) < priority_key(-1.0, 0.0)
    assert priority_key(-1.0, 0.0) < priority_key(30.0, 13.89) < priority_key(1.0, 0.0)
    # on its route's last edge: released to SUMO (drives it out), an obstacle for the others
    assert [s.id for s in released] == ["x"]
