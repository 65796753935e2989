"""Bad vehicle states at the planner's intake (``confirmation.confirm``) on the small crossing map:
NaN/inf fields, positions off the map or beside their lane, unknown lanes, empty or impossible
routes, route indices out of range, duplicate and empty ids, and states with every field random.
Nothing raises; every bad vehicle is excluded with its named reason; every good vehicle is still
planned (a task) or released to SUMO; a planned vehicle has a finite path, goal and priority."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dsip_ros.types import StateSnapshot, VehicleState
from planner_node.intake import confirmation as c
from tests.helpers.fuzz import ci_settings, run_check
from tests.planner_node.planner_doubles import crossing_map

MAP = crossing_map()
LANES = tuple(lane.lane_id for lane in MAP.lanes)
EDGES = tuple(edge for edge, _ in MAP.edges)
REASONS = (c.EXCLUDE_NON_FINITE, c.EXCLUDE_UNKNOWN_LANE, c.EXCLUDE_OFF_MAP, c.EXCLUDE_OFF_LANE,
           c.EXCLUDE_BAD_ROUTE, c.EXCLUDE_NO_PATH, c.EXCLUDE_DUPLICATE)
SETTINGS = c.ConfirmationSettings()
LIMIT = 100.0 + SETTINGS.map_margin_m        # |x|, |y| beyond this: off the map
NON_FINITE = st.sampled_from([math.nan, math.inf, -math.inf])
ANY_FLOAT = st.floats()


def _state(vid: str, x: float, y: float, lane: str, route: tuple[str, ...], index: int, speed: float,
           heading: float, accel: float) -> VehicleState:
    return VehicleState(id=vid, x_m=x, y_m=y, heading_rad=heading, speed_mps=speed, accel_mps2=accel,
                        lane_id=lane, route_edges=route, route_index=index)


@st.composite
def good_state(draw, vid: str) -> VehicleState:
    """A vehicle where the map has room for it: approaching from the west or the south, inside
    the junction, or on its exit lane; up to 1 m beside its lane's centreline."""
    where = draw(st.sampled_from(["west", "south", "junction", "exit"]))
    along, side = draw(st.floats(-95, -10)), draw(st.floats(-1, 1))
    kw = {"speed": draw(st.floats(0, 14)), "heading": draw(st.floats(-4, 4)), "accel": draw(st.floats(-5, 3))}
    if where == "west":
        return _state(vid, along, -1.6 + side, "w_0", ("w", "e"), 0, **kw)
    if where == "south":
        return _state(vid, 1.6 + side, along, "s_0", ("s", "n"), 0, **kw)
    if where == "junction":
        return _state(vid, draw(st.floats(-4.5, 4.5)), -1.6 + side, ":c_0_0", ("w", "e"), 0, **kw)
    return _state(vid, -along, -1.6 + side, "e_0", ("w", "e"), 1, **kw)


@st.composite
def bad_state(draw, vid: str) -> tuple[VehicleState, str]:
    """A good vehicle with one fault, and the reason it must be excluded with."""
    base = draw(good_state(vid))
    fault = draw(st.sampled_from(REASONS[:-1]))
    if fault == c.EXCLUDE_NON_FINITE:
        name = draw(st.sampled_from(["x_m", "y_m", "heading_rad", "speed_mps", "accel_mps2", "length_m",
                                     "width_m"]))
        return dataclasses.replace(base, **{name: draw(NON_FINITE)}), fault
    if fault == c.EXCLUDE_OFF_MAP:
        far = draw(st.floats(LIMIT + 1e-6, 1e300)) * draw(st.sampled_from([1, -1]))
        name = draw(st.sampled_from(["x_m", "y_m"]))
        return dataclasses.replace(base, **{name: far}), fault
    if fault == c.EXCLUDE_UNKNOWN_LANE:
        lane = draw(st.sampled_from(["", "w", "w_1", ":c_0", "W_0", " w_0"])
                    | st.text(max_size=8).filter(lambda t: t not in LANES))
        return dataclasses.replace(base, lane_id=lane), fault
    if fault == c.EXCLUDE_OFF_LANE:
        # on the west approach, more than half a lane width + the tolerance beside it
        dy = draw(st.floats(1.6 + SETTINGS.lane_tolerance_m + 1e-3, 80)) * draw(st.sampled_from([1, -1]))
        return _state(vid, draw(st.floats(-95, -10)), -1.6 + dy, "w_0", ("w", "e"), 0, 10.0, 0.0, 0.0), fault
    if fault == c.EXCLUDE_BAD_ROUTE:
        if draw(st.booleans()):
            return dataclasses.replace(base, route_edges=()), fault
        n = len(base.route_edges)
        index = draw(st.sampled_from([-1, n, n + 1, 2**31 - 1, -(2**31)]) | st.integers(-(2**31), -1))
        return dataclasses.replace(base, route_index=index), fault
    # no path to the route's last edge from the west approach
    route = draw(st.sampled_from([("w", "n"), ("w", "s"), ("w", "e", "s"), ("w", "nowhere"), ("w", "")]))
    return _state(vid, draw(st.floats(-95, -10)), -1.6, "w_0", route, 0, 10.0, 0.0, 0.0), fault


@st.composite
def junk_state(draw, vid: str) -> VehicleState:
    """Every field random (the id excepted: it stays unique)."""
    return VehicleState(
        id=vid, x_m=draw(st.floats(-110, 110) | ANY_FLOAT), y_m=draw(st.floats(-110, 110) | ANY_FLOAT),
        heading_rad=draw(ANY_FLOAT), speed_mps=draw(ANY_FLOAT), accel_mps2=draw(ANY_FLOAT),
        lane_id=draw(st.sampled_from(LANES) | st.text(max_size=5)),
        route_edges=tuple(draw(st.lists(st.sampled_from(EDGES) | st.text(max_size=3), max_size=4))),
        route_index=draw(st.integers(-1, 4) | st.integers(-(2**31), 2**31 - 1)),
        length_m=draw(st.floats(0, 20) | ANY_FLOAT), width_m=draw(st.floats(0, 4) | ANY_FLOAT))


@st.composite
def confirmation_inputs(draw):
    """(snapshot, released_before, {id: expected reason or None for good, "junk" for junk})."""
    goods = [draw(good_state(f"g{i}")) for i in range(draw(st.integers(0, 6)))]
    bads = [draw(bad_state(f"b{i}")) for i in range(draw(st.integers(0, 6)))]
    junk = [draw(junk_state(f"j{i}" if i else "")) for i in range(draw(st.integers(0, 4)))]
    expected = {s.id: None for s in goods}
    expected.update({s.id: reason for s, reason in bads})
    expected.update({s.id: "junk" for s in junk})
    vehicles = draw(st.permutations(goods + [s for s, _ in bads] + junk))
    # repeated ids (of good vehicles) after their first appearance: the first one counts
    again = draw(st.lists(st.sampled_from(goods), max_size=3)) if goods else []
    dupes = [dataclasses.replace(s, x_m=s.x_m + 1.0) for s in again]
    released_before = frozenset(draw(st.lists(st.sampled_from([s.id for s in goods] or [""]), max_size=2)))
    step_length = draw(st.just(0.1) | ANY_FLOAT)
    snap = StateSnapshot(step=4, time_s=0.4, step_length_s=step_length, vehicles=tuple(vehicles + dupes))
    return snap, released_before, expected, len(dupes)


def _first_cheap_fault(s: VehicleState) -> str | None:
    """The reason confirm() must give a junk vehicle, as far as the cheap checks decide it."""
    if not s.is_finite():
        return c.EXCLUDE_NON_FINITE
    if abs(s.x_m) > LIMIT or abs(s.y_m) > LIMIT:
        return c.EXCLUDE_OFF_MAP
    if s.lane_id not in LANES:
        return c.EXCLUDE_UNKNOWN_LANE
    return None


def check_confirmation(case) -> list[str]:
    snap, released_before, expected, n_dupes = case
    out = c.confirm(snap, c.MapIndex(MAP), SETTINGS, released_before=released_before)
    assert len(out.tasks) + len(out.released) + len(out.excluded) == len(snap.vehicles)
    planned = [t.state.id for t in out.tasks]
    released = [s.id for s in out.released]
    excluded = {}
    dupes = 0
    for e in out.excluded:
        assert e.reason in REASONS, e
        if e.reason == c.EXCLUDE_DUPLICATE:
            dupes += 1
            assert e.vehicle_id in excluded or e.vehicle_id in planned or e.vehicle_id in released
            continue
        assert e.vehicle_id not in excluded
        excluded[e.vehicle_id] = e.reason
    assert dupes == n_dupes
    assert len(set(planned) | set(released)) == len(planned) + len(released)
    for vid, want in expected.items():
        if want is None:          # good: planned or released, never excluded
            assert vid not in excluded, (vid, excluded[vid])
        elif want == "junk":
            cheap = _first_cheap_fault(next(s for s in snap.vehicles if s.id == vid))
            if cheap is not None:
                assert excluded.get(vid) == cheap, (vid, cheap, excluded.get(vid))
        else:
            assert excluded.get(vid) == want, (vid, want, excluded.get(vid))
    for task in out.tasks:
        assert np.isfinite(task.path_xy_m).all(), task.state
        assert math.isfinite(task.along_m) and math.isfinite(task.speed_limit_mps), task.state
    return ([f"excluded: {e.reason}" for e in out.excluded] + ["planned"] * len(out.tasks)
            + ["released"] * len(out.released))


def warm_up() -> None:
    """Compile the kernels confirm() calls before anything is timed (a fresh checkout compiles)."""
    check_confirmation((StateSnapshot(0, 0.0, 0.1, (_state("w", -40.0, -1.6, "w_0", ("w", "e"), 0, 10.0,
                                                           0.0, 0.0),)), frozenset(), {"w": None}, 0))


STRATEGY = confirmation_inputs()


@pytest.fixture(scope="module", autouse=True)
def _compiled() -> None:
    warm_up()


@ci_settings(max_examples=300)
@given(STRATEGY)
def test_bad_states_are_excluded_with_their_reason_and_good_ones_planned(case) -> None:
    run_check(check_confirmation, case)
