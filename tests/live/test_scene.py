"""The pure scene builder: who drives a vehicle, boxes, lines, the static scene, the status."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsip_ros import types as t
from dsip_ros.live import scene as sc
from tests.live.util import crossing_map, plan, snapshot
from tests.planner_node.planner_doubles import west

SETTINGS = sc.SceneSettings()


def _traj(source: int, valid_until_s: float = 10.0) -> t.Trajectory:
    return t.Trajectory("w1", 1, 0.0, 0.1, np.zeros((4, 2)), valid_until_s=valid_until_s, source=source)


@pytest.mark.parametrize(("speed", "trajectory", "expected"), [
    (10.0, _traj(t.SOURCE_DIFFUSION), sc.DRIVER_PLANNER),
    (10.0, _traj(t.SOURCE_FALLBACK), sc.DRIVER_FALLBACK),
    (10.0, _traj(t.SOURCE_SIGNAL), sc.DRIVER_SUMO),
    (10.0, None, sc.DRIVER_SUMO),
    (10.0, _traj(t.SOURCE_DIFFUSION, valid_until_s=0.5), sc.DRIVER_SUMO),    # expired at t = 1 s
    (0.05, _traj(t.SOURCE_DIFFUSION), sc.DRIVER_STOPPED),                     # standing wins
    (0.0, None, sc.DRIVER_STOPPED),
])
def test_who_drives_a_vehicle(speed, trajectory, expected):
    assert sc.driver_of(west("w1", -50.0, speed=speed), trajectory, 1.0, SETTINGS) == expected


def test_the_box_lies_behind_the_front_bumper_along_the_heading():
    state = t.VehicleState(id="v", x_m=10.0, y_m=5.0, heading_rad=math.pi / 2, speed_mps=3.0, accel_mps2=0.0,
                           lane_id="l", route_edges=("a",), length_m=5.0, width_m=2.0)
    box = sc.vehicle_box(state, sc.DRIVER_SUMO)
    assert (box.centre_x_m, box.centre_y_m) == pytest.approx((10.0, 2.5))
    corners = box.corners_xy_m()
    # heading north: front corners at y = 5 (the bumper), rear ones at y = 0, 1 m either side
    assert sorted(map(tuple, np.round(corners, 9))) == [(9.0, 0.0), (9.0, 5.0), (11.0, 0.0), (11.0, 5.0)]
    assert corners[0] == pytest.approx([9.0, 5.0])        # front left is west of the axis


def test_trajectory_lines_take_every_nth_point_and_always_the_last():
    tr = t.Trajectory("v", 3, 0.0, 0.1, np.c_[np.arange(10.0), np.zeros(10)], valid_until_s=1.0)
    (line,) = sc.trajectory_lines([tr], sc.SceneSettings(trajectory_stride=4))
    assert line.points_xy_m[:, 0].tolist() == [0.0, 4.0, 8.0, 9.0]
    assert (line.vehicle_id, line.plan_id, line.source) == ("v", 3, t.SOURCE_DIFFUSION)
    (every,) = sc.trajectory_lines([tr], sc.SceneSettings(trajectory_stride=1))
    assert len(every.points_xy_m) == 10
    (exact,) = sc.trajectory_lines([tr], sc.SceneSettings(trajectory_stride=3))   # 9 = 3 * 3: no repeat
    assert exact.points_xy_m[:, 0].tolist() == [0.0, 3.0, 6.0, 9.0]


def test_a_frame_counts_the_drivers_and_skips_vehicles_with_bad_states():
    snap = snapshot(8)
    bad = t.VehicleState(id="nan", x_m=math.nan, y_m=0.0, heading_rad=0.0, speed_mps=1.0, accel_mps2=0.0,
                         lane_id="w_0", route_edges=("w",))
    snap = t.StateSnapshot(step=snap.step, time_s=snap.time_s, step_length_s=0.1,
                           vehicles=(*snap.vehicles, bad))
    frame = sc.build_frame(snap, plan(8, 2))
    assert [v.vehicle_id for v in frame.vehicles] == ["w1", "s1"]
    drivers = {v.vehicle_id: v.driver for v in frame.vehicles}
    assert drivers == {"w1": sc.DRIVER_PLANNER, "s1": sc.DRIVER_STOPPED}
    assert frame.counts == {sc.DRIVER_PLANNER: 1, sc.DRIVER_FALLBACK: 0, sc.DRIVER_SUMO: 0,
                            sc.DRIVER_STOPPED: 1}
    assert frame.plan_id == 2 and len(frame.trajectories) == 2


def test_without_a_plan_every_moving_vehicle_is_sumo_driven_and_there_are_no_lines():
    frame = sc.build_frame(snapshot(3), None)
    assert frame.counts[sc.DRIVER_SUMO] == 1 and frame.counts[sc.DRIVER_STOPPED] == 1
    assert frame.trajectories == () and frame.plan_id is None


def test_the_static_scene_has_every_lane_the_junction_and_a_zone_on_each_crossing_movement():
    static = sc.static_scene(crossing_map())
    assert {ln.lane_id for ln in static.lanes} == {"w_0", ":c_0_0", "e_0", "s_0", ":c_1_0", "n_0"}
    assert {ln.lane_id for ln in static.lanes if ln.internal} == {":c_0_0", ":c_1_0"}
    assert static.centre_xy_m == pytest.approx((0.0, 0.0))
    assert len(static.junction_xy_m) == 4
    # the two movements cross once: one zone on each, each along its own path, around the crossing
    assert sorted(z.movement[0] for z in static.zones) == ["s_0", "w_0"]
    for z in static.zones:
        pts = np.asarray(z.points_xy_m)
        if z.movement[0] == "w_0":
            assert np.allclose(pts[:, 1], -1.6) and pts[0, 0] < 1.6 < pts[-1, 0]
        else:
            assert np.allclose(pts[:, 0], 1.6) and pts[0, 1] < -1.6 < pts[-1, 1]
        assert z.other != z.movement
    assert sc.static_scene(crossing_map(), sc.SceneSettings(zones=False)).zones == ()


def test_a_map_without_lanes_cannot_be_drawn():
    empty = t.IntersectionMap(network_id="none", lanes=(), edges=(), bounds_m=(0, 0, 1, 1))
    with pytest.raises(sc.SceneError, match="no lanes"):
        sc.static_scene(empty)


@pytest.mark.parametrize("kwargs", [{"stopped_below_mps": -1.0}, {"stopped_below_mps": math.nan},
                                    {"trajectory_stride": 0}, {"trajectory_stride": 2.5},
                                    {"trajectory_stride": True}])
def test_bad_scene_settings_are_refused_with_a_reason(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        sc.SceneSettings(**kwargs)


def test_the_status_line_names_the_query_and_warns_on_an_exceeded_budget():
    status = sc.StatusView(plan_id=7, step=28, time_s=2.8, query_latency_ms=12.25, vehicles_active=5,
                           vehicles_planned=4, vehicles_excluded=0, conflicts_found=3, conflicts_resolved=3,
                           cbs_nodes_expanded=9, fallbacks=1, fallbacks_total=6, budget_exceeded=False)
    text = status.text()
    for part in ("plan 7", "step 28", "12.2 ms", "4/5 planned", "1 fallbacks (6 total)", "3/3 resolved"):
        assert part in text
    assert not status.warning
    import dataclasses

    over = dataclasses.replace(status, budget_exceeded=True)
    assert over.warning and "CBS budget exceeded" in over.text()
    assert dataclasses.replace(status, vehicles_excluded=2).warning
