"""Every dsip_msgs type crosses between two OS processes over loopback DDS, every field intact."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node

from tests.helpers.echo_node import QOS, topic_of
from tests.helpers.messages import filled, message_class

pytestmark = pytest.mark.integration

MSG_DIR = Path(__file__).resolve().parents[2] / "msgs" / "dsip_msgs" / "msg"
DSIP_TYPES = sorted(f"dsip_msgs/{p.stem}" for p in MSG_DIR.glob("*.msg"))
ECHO = Path(__file__).resolve().parents[1] / "helpers" / "echo_node.py"


def test_every_message_file_is_covered() -> None:
    assert len(DSIP_TYPES) >= 10
    assert "dsip_msgs/VehicleStateArray" in DSIP_TYPES and "dsip_msgs/PlannerStatus" in DSIP_TYPES


def test_every_dsip_type_round_trips_across_processes(spawn) -> None:
    echo = spawn([str(ECHO), *DSIP_TYPES])
    assert echo.stdout.readline().strip() == "READY", "echo process did not start"
    rclpy.init()
    node = Node("dsip_test_sender")
    try:
        received: dict[str, object] = {}
        sent = {name: filled(message_class(name)) for name in DSIP_TYPES}
        pubs = {}
        for name in DSIP_TYPES:
            cls = message_class(name)
            pubs[name] = node.create_publisher(cls, f"/rt_in/{topic_of(name)}", QOS)
            node.create_subscription(
                cls, f"/rt_out/{topic_of(name)}",
                lambda msg, name=name: received.setdefault(name, msg), QOS,
            )
        deadline = time.monotonic() + 30.0
        while len(received) < len(DSIP_TYPES) and time.monotonic() < deadline:
            for name in DSIP_TYPES:
                if name not in received:
                    pubs[name].publish(sent[name])
            rclpy.spin_once(node, timeout_sec=0.2)
        missing = sorted(set(DSIP_TYPES) - set(received))
        assert not missing, f"no echo for {missing} within 30 s (echo output: {echo.poll()})"
        for name in DSIP_TYPES:
            assert received[name] == sent[name], f"{name} changed crossing processes"
        # the filler really set non-defaults: a fresh message differs from the sent one
        for name in DSIP_TYPES:
            assert message_class(name)() != sent[name], f"{name} was sent with default values only"
    finally:
        node.destroy_node()
        rclpy.shutdown()
