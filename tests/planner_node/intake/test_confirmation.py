import dataclasses
import math

import numpy as np
import pytest

from planner_node.intake.confirmation import (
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
)
from tests.planner_node.planner_doubles import crossing_map, snapshot, south, west


def _confirm(*args):
    c = confirm(*args)
    return c.tasks, c.excluded, c.released


def test_valid_vehicles_get_paths_and_distances_to_the_entry():
    index = MapIndex(crossing_map())
    snap = snapshot(west("a", -40.0), south("b", -20.0))
    tasks, excluded, _ = _confirm(snap, index, ConfirmationSettings())
    assert excluded == []
    a, b = tasks
    assert a.path_xy_m[0].tolist() == [-40.0, -1.6]
    assert np.allclose(a.path_xy_m[:, 1], -1.6)
    assert b.along_m == pytest.approx(15.0) and a.along_m == pytest.approx(35.0)
    assert a.speed_limit_mps > 0 and a.lanes[0] == a.state.lane_id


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
    # on its route's last edge: released to SUMO (drives it out), an obstacle for the others
    assert [s.id for s in released] == ["x"]


def _on_exit(vid: str, x: float, speed: float = 13.0):
    return dataclasses.replace(west(vid, x, speed), lane_id="e_0", route_index=1)


def test_a_vehicle_sumo_would_brake_hard_is_planned_on_past_the_release_point():
    # e_0 starts at x = 5; "close" is 43 m into it, 1.6 m (bumper to bumper) behind "lead", both at
    # 13 m/s: Krauss (tau 0.1 s, minGap 1.5 m) would brake it at about 4 m/s^2 right away
    lead, close = _on_exit("lead", 53.0), _on_exit("close", 46.4)
    ok = _on_exit("ok", 35.0)           # 6.4 m behind "close": released as before
    c = confirm(snapshot(lead, close, ok), MapIndex(crossing_map()), ConfirmationSettings())
    assert [s.id for s in c.released] == ["lead", "ok"]
    assert [task.state.id for task in c.tasks] == ["close"]
    assert c.held == ("close",) and c.close_releases == ()
    assert c.released_braking == frozenset()     # 6.4 m >= 1.5 + 0.3 x 13 (the prediction's headway)
    # closing on a slower leader with a gap that would do at the same speed: held as well
    slow, fast = _on_exit("slow", 53.0, 6.0), _on_exit("fast", 42.0, 13.0)
    c = confirm(snapshot(slow, fast), MapIndex(crossing_map()), ConfirmationSettings())
    assert c.held == ("fast",) and [s.id for s in c.released] == ["slow"]


def test_at_release_by_m_it_is_released_anyway_counted_and_predicted_braking():
    lead, close = _on_exit("lead", 75.0), _on_exit("close", 68.4)   # 63.4 m in, past release_by_m = 60
    c = confirm(snapshot(lead, close), MapIndex(crossing_map()), ConfirmationSettings())
    assert [s.id for s in c.released] == ["lead", "close"] and c.tasks == []
    assert c.close_releases == ("close",) and c.held == ()
    assert c.released_braking == frozenset({"close"})
    # release_by_m = release_after_m: the old rule, every vehicle released at 25 m
    c = confirm(snapshot(_on_exit("lead", 53.0), _on_exit("close", 46.4)), MapIndex(crossing_map()),
                ConfirmationSettings(release_by_m=25.0))
    assert c.held == () and c.close_releases == ("close",)


def test_release_settings_are_validated():
    with pytest.raises(ValueError, match="release_after_m <= release_by_m"):
        ConfirmationSettings(release_after_m=30.0, release_by_m=20.0)
    with pytest.raises(ValueError, match="release_max_brake_mps2"):
        ConfirmationSettings(release_max_brake_mps2=-1.0)


def test_a_release_is_never_taken_back():
    lead, close = _on_exit("lead", 53.0), _on_exit("close", 46.4)   # would be held (see above)
    c = confirm(snapshot(lead, close), MapIndex(crossing_map()), ConfirmationSettings(),
                released_before=frozenset({"close"}))
    assert [s.id for s in c.released] == ["lead", "close"] and c.held == () and c.close_releases == ()


@pytest.mark.parametrize("step_length_s", [0.0, -0.1, math.nan])
def test_a_snapshot_without_a_usable_step_length_is_still_confirmed(step_length_s):
    snap = dataclasses.replace(snapshot(_on_exit("lead", 53.0), _on_exit("close", 46.4), west("a", -40.0)),
                               step_length_s=step_length_s)
    c = confirm(snap, MapIndex(crossing_map()), ConfirmationSettings())
    assert c.held == ("close",) and [task.state.id for task in c.tasks] == ["close", "a"]
