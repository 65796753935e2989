from __future__ import annotations

import math

import numpy as np
import pytest

from dsip_ros import conversions as cv
from dsip_ros import types as t


def test_time_conversions_exact() -> None:
    msg = cv.time_to_msg(12.3)
    assert (msg.sec, msg.nanosec) == (12, 300_000_000)
    assert cv.time_from_msg(msg) == pytest.approx(12.3)
    with pytest.raises(ValueError, match="finite"):
        cv.time_to_msg(math.nan)


def test_snapshot_round_trip() -> None:
    snap = t.StateSnapshot(
        step=7, time_s=0.8, step_length_s=0.1,
        vehicles=(t.VehicleState("v.1", 1.5, -2.0, 0.3, 9.0, -1.0, "E0_1", ("E0", "E3"), 0, 5.0, 1.8),),
    )
    assert cv.snapshot_from_msg(cv.snapshot_to_msg(snap)) == snap


def test_trajectory_round_trip_with_and_without_optional_fields() -> None:
    pts = np.array([[0.0, 0.0], [1.0, 0.5], [2.0, 1.0]])
    plain = t.Trajectory("a", 3, 1.2, 0.1, pts, 5.0)
    full = t.Trajectory("a", 3, 1.2, 0.1, pts, 5.0, t.SOURCE_FALLBACK, np.array([0.1, 0.2, 0.3]),
                        np.array([1.0, 2.0, 3.0]))
    for traj in (plain, full):
        assert cv.trajectory_from_msg(cv.trajectory_to_msg(traj)) == traj
    assert cv.trajectory_from_msg(cv.trajectory_to_msg(plain)).headings_rad is None


def test_malformed_trajectory_messages_rejected() -> None:
    msg = cv.trajectory_to_msg(t.Trajectory("a", 1, 0.0, 0.1, np.zeros((2, 2)), 1.0))
    msg.points[0].has_heading = True
    with pytest.raises(ValueError, match="some points only"):
        cv.trajectory_from_msg(msg)
    msg.points = []
    with pytest.raises(ValueError, match="no points"):
        cv.trajectory_from_msg(msg)


def test_plan_command_map_round_trip() -> None:
    traj = t.Trajectory("b", 9, 0.4, 0.1, np.ones((4, 2)), 2.0)
    plan = t.Plan(plan_id=9, step=4, time_s=0.4, trajectories=(traj,))
    assert cv.plan_from_msg(cv.plan_to_msg(plan)) == plan
    cmd = t.VehicleCommand("b", 5, t.MODE_TRAJECTORY, 1.0, 2.0, 0.5, 3.0, 9, "")
    assert cv.command_from_msg(cv.command_to_msg(cmd)) == cmd
    imap = t.IntersectionMap(
        network_id="n",
        lanes=(t.LaneShape("E0_0", "E0", 0, 3.2, 13.89, ((0.0, 0.0), (10.0, 0.0)), (":J_0_0",)),),
        edges=(("E0", ("E0_0",)),),
        bounds_m=(-1.0, -2.0, 3.0, 4.0),
        conflict_area_xy_m=((0.0, 0.0), (1.0, 0.0), (1.0, 1.0)),
    )
    back = cv.map_from_msg(cv.map_to_msg(imap))
    assert back.lanes[0].lane_id == "E0_0" and back.lanes[0].centerline_xy_m == imap.lanes[0].centerline_xy_m
    assert back.bounds_m == imap.bounds_m and back.edges == imap.edges
    assert back.lanes[0].width_m == pytest.approx(3.2) and back.conflict_area_xy_m == imap.conflict_area_xy_m


def test_trajectory_is_immutable_and_validated() -> None:
    traj = t.Trajectory("a", 1, 0.0, 0.1, np.zeros((3, 2)), 1.0)
    with pytest.raises(ValueError):
        traj.points_xy_m[0, 0] = 1.0
    with pytest.raises(ValueError, match=r"\(T, 2\)"):
        t.Trajectory("a", 1, 0.0, 0.1, np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match="headings_rad"):
        t.Trajectory("a", 1, 0.0, 0.1, np.zeros((3, 2)), 1.0, headings_rad=np.zeros(2))
