"""The plan topic's QoS (dsip_ros.qos.PLAN_QOS) over loopback DDS: a reader that joins late (a
restarted executor host) gets the newest plan at once, and the readers with other profiles (the
bridge, the live view's best-effort one) still match the planner's writer."""

from __future__ import annotations

import time

import numpy as np
import pytest
import rclpy
from dsip_msgs.msg import Plan
from rclpy.node import Node

from dsip_ros import qos, topics, wire
from dsip_ros import types as t
from sim_bridge.lockstep import plan_header_from_cdr

pytestmark = pytest.mark.integration


def _plan(step: int) -> bytes:
    traj = t.Trajectory(vehicle_id="v", plan_id=step, start_time_s=step * 0.1, time_step_s=0.1,
                        points_xy_m=np.zeros((3, 2)), valid_until_s=step * 0.1 + 0.2)
    return wire.encode_plan(t.Plan(plan_id=step, step=step, time_s=step * 0.1, trajectories=(traj,)))


def _spin_until(node: Node, done, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not done() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)


def test_a_late_reader_gets_the_newest_plan_at_once_and_other_readers_still_match() -> None:
    rclpy.init()
    planner = Node("dsip_test_planner")
    late = Node("dsip_test_late_host")
    try:
        pub = planner.create_publisher(Plan, topics.PLAN, qos.PLAN_QOS)
        early: list[int] = []
        planner.create_subscription(Plan, topics.PLAN, lambda d: early.append(plan_header_from_cdr(d)[1]),
                                    qos.PLAN_QOS, raw=True)
        live: list[int] = []
        planner.create_subscription(Plan, topics.PLAN, lambda d: live.append(plan_header_from_cdr(d)[1]),
                                    qos.LIVE_VIEW_QOS, raw=True)
        _spin_until(planner, lambda: pub.get_subscription_count() >= 2)
        for step in (4, 8, 12):
            pub.publish(_plan(step))
            _spin_until(planner, lambda step=step: step in early and step in live)
        assert early == [4, 8, 12] and live[-1] == 12
        got: list[int] = []
        late.create_subscription(Plan, topics.PLAN, lambda d: got.append(plan_header_from_cdr(d)[1]),
                                 qos.PLAN_QOS, raw=True)
        _spin_until(late, lambda: bool(got))      # nothing published since: only the latched plan
        assert got == [12]
    finally:
        late.destroy_node()
        planner.destroy_node()
        rclpy.shutdown()
