"""Executor nodes appear and disappear with their vehicles, seen through the ROS graph.

Bridge (realtime, so the graph can be watched while vehicles come and go) and one executor host
run as processes on the session domain; this test process counts ``veh_*`` node names with
``get_node_names()`` and compares them with the vehicles in the latest states.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest
import rclpy
from dsip_msgs.msg import VehicleStateArray
from rclpy.node import Node

from dsip_ros import qos, topics
from dsip_ros.config import BridgeConfig, ScenarioChoice, bridge_param_values, ros_param_args
from vehicle_agents.assignment import NODE_PREFIX, vehicle_node_name

pytestmark = pytest.mark.integration

DURATION_S = 50.0
RTF = 5.0


def test_vehicle_nodes_follow_the_vehicles(spawn, tmp_path: Path) -> None:
    cfg = BridgeConfig(scenario=ScenarioChoice(duration_s=DURATION_S, density="HigD"),
                       out_dir=tmp_path / "r", sync="realtime", realtime_factor=RTF,
                       expected_subscribers=2, settle_s=0.5)
    spawn([sys.executable, "-m", "vehicle_agents.host", "--sync", "realtime"])
    bridge = spawn([sys.executable, "-m", "sim_bridge.node", *ros_param_args(bridge_param_values(cfg))])
    rclpy.init()
    node = Node("dsip_test_graph_watcher")
    latest: list[set[str]] = [set()]
    node.create_subscription(
        VehicleStateArray, topics.VEHICLE_STATES,
        lambda m: latest.__setitem__(0, {v.id for v in m.vehicles}), qos.STATES_QOS,
    )
    ever_seen: set[str] = set()
    samples: list[tuple[int, float]] = []
    disappeared: set[str] = set()
    try:
        deadline = time.monotonic() + 120
        next_sample = 0.0
        while bridge.poll() is None and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
            if time.monotonic() >= next_sample and latest[0]:
                next_sample = time.monotonic() + 0.5
                names = {n for n in node.get_node_names() if n.startswith(NODE_PREFIX)}
                expected = {vehicle_node_name(v) for v in latest[0]}
                ever_seen |= names
                union = names | expected
                samples.append((len(names), len(names & expected) / len(union) if union else 1.0))
                disappeared |= ever_seen - names
    finally:
        node.destroy_node()
        rclpy.shutdown()
    assert bridge.returncode == 0, bridge.stdout.read()[-3000:]
    assert len(samples) >= 10
    counts = [n for n, _ in samples]
    assert max(counts) >= 40, f"vehicle nodes never reached the active count: {counts}"
    # graph and states agree closely (discovery lags by a few hundred ms at ~10 arrivals/s)
    overlaps = sorted(o for n, o in samples if n > 10)
    assert overlaps and overlaps[len(overlaps) // 2] > 0.85, overlaps
    # nodes of vehicles that left the network were destroyed
    assert disappeared, "no vehicle node ever disappeared although vehicles arrived"
