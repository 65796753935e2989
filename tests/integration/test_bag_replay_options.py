"""dsip replay options through real processes: --start-offset keeps the latched map, --clock
publishes bag time, --loop plays again, --exclude leaves topics out."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.qos_yaml import QosData
from dsip_ros.bag.writer import BagWriter
from dsip_ros.qos import CLOCK_QOS
from tests.bag.util import DSIP, T0_NS, LineWaiter

pytestmark = pytest.mark.integration

LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _bag(path: Path) -> None:
    with BagWriter(path) as w:
        w.add_topic(TopicInfo("/map_like", "std_msgs/msg/String", (QosData(durability="transient_local"),)))
        w.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
        w.add_topic(TopicInfo("/noise", "std_msgs/msg/String"))
        w.write("/map_like", serialize_message(String(data="the map")), T0_NS)
        for i in range(20):
            t = T0_NS + (i + 1) * 50_000_000
            w.write("/chat", serialize_message(String(data=f"c{i}")), t)
            w.write("/noise", serialize_message(String(data="n")), t + 1)


def _collect(node: Node, until, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not until() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)


def test_start_offset_clock_exclude(spawn, tmp_path: Path) -> None:
    _bag(tmp_path / "b")
    got: dict[str, list] = {"/map_like": [], "/chat": [], "/noise": [], "/clock": []}
    rclpy.init()
    node = Node("dsip_test_replay_options")
    try:
        node.create_subscription(String, "/map_like", lambda m: got["/map_like"].append(m.data), LATCHED)
        node.create_subscription(String, "/chat", lambda m: got["/chat"].append(m.data), 50)
        node.create_subscription(String, "/noise", lambda m: got["/noise"].append(m.data), 50)
        node.create_subscription(Clock, "/clock", lambda m: got["/clock"].append(m.clock), CLOCK_QOS)
        player = spawn([*DSIP, "replay", str(tmp_path / "b"), "--start-offset", "0.5", "--clock", "50",
                        "--exclude", "/noise", "--wait-for-subscribers", "30"])
        out = LineWaiter(player)
        _collect(node, lambda: len(got["/chat"]) >= 11 and player.poll() is not None, 60)
        assert player.wait(timeout=30) == 0, out.join()
        _collect(node, lambda: False, 0.3)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    assert got["/map_like"] == ["the map"]                   # latched, before the offset: still sent
    assert got["/chat"] == [f"c{i}" for i in range(9, 20)]   # log times >= start + 0.5 s
    assert got["/noise"] == []
    stamps = [c.sec * 10**9 + c.nanosec for c in got["/clock"]]
    assert len(stamps) >= 3 and stamps == sorted(stamps)
    assert stamps[0] >= T0_NS + 500_000_000 and stamps[-1] <= T0_NS + 1_100_000_000


def test_loop_plays_again(spawn, tmp_path: Path) -> None:
    _bag(tmp_path / "b")
    chat: list[str] = []
    rclpy.init()
    node = Node("dsip_test_replay_loop")
    try:
        node.create_subscription(String, "/chat", lambda m: chat.append(m.data), 50)
        spawn([*DSIP, "replay", str(tmp_path / "b"), "--loop", "--rate", "4", "--topics", "/chat",
               "--wait-for-subscribers", "30"])
        _collect(node, lambda: len(chat) >= 45, 60)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    assert chat[:40] == [f"c{i}" for i in range(20)] * 2
