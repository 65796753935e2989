"""A bag written by rosbags (with a type this machine does not have) is replayed by dsip replay:
the known topics byte for byte, the unknown one skipped and named."""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from std_msgs.msg import String

from tests.bag.util import DSIP, LineWaiter

pytestmark = pytest.mark.integration

T0 = 1_700_000_000_000_000_000


def _rosbags_bag(path: Path) -> list[bytes]:
    store = get_typestore(Stores.ROS2_JAZZY)
    store.register(get_types_from_msg("float64 value\nstring label\n", "unknown_pkg/msg/Thing"))
    RString = store.types["std_msgs/msg/String"]
    Thing = store.types["unknown_pkg/msg/Thing"]
    known = []
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_known = w.add_connection("/known", "std_msgs/msg/String", typestore=store)
        c_unknown = w.add_connection("/unknown", "unknown_pkg/msg/Thing", typestore=store)
        for i in range(5):
            data = store.serialize_cdr(RString(data=f"from rosbags {i}"), "std_msgs/msg/String")
            known.append(bytes(data))
            w.write(c_known, T0 + i * 50_000_000, data)
            w.write(c_unknown, T0 + i * 50_000_000 + 1,
                    store.serialize_cdr(Thing(value=float(i), label="x"), "unknown_pkg/msg/Thing"))
    return known


def test_rosbags_bag_with_unknown_type_replays_known_topics(spawn, tmp_path: Path) -> None:
    bag = tmp_path / "theirs"
    expected = _rosbags_bag(bag)
    received: list[bytes] = []
    rclpy.init()
    node = Node("dsip_test_foreign")
    try:
        node.create_subscription(String, "/known", received.append, 10, raw=True)
        player = spawn([*DSIP, "replay", str(bag),
                        "--wait-for-subscribers", "30"])
        out = LineWaiter(player)
        deadline = time.monotonic() + 40
        while len(received) < len(expected) and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        assert player.wait(timeout=30) == 0, out.join()
    finally:
        node.destroy_node()
        rclpy.shutdown()
    text = out.join()
    # the payloads arrive unchanged; Fast DDS pads a serialized payload to a multiple of 4 bytes on
    # the wire (rosbags writes them unpadded), so a payload may gain up to 3 zero bytes at its end
    assert len(received) == len(expected)
    for got, want in zip(received, expected, strict=True):
        assert got[: len(want)] == want
        assert got[len(want):] == b"\x00" * (len(got) - len(want)) and len(got) - len(want) < 4
    assert "skipping /unknown: type unknown_pkg/msg/Thing is not installed" in text
    assert "published 5 messages on 1 topics" in text


def test_bad_bags_give_clear_cli_errors(ros_env, tmp_path: Path) -> None:
    import subprocess

    rnd = tmp_path / "random.mcap"
    rnd.write_bytes(b"\x13\x37" * 500)
    cases = {
        str(tmp_path / "missing"): "no bag at",
        str(rnd): "not an MCAP file",
    }
    for path, message in cases.items():
        for verb in (["replay", path], ["bag", "info", path]):
            result = subprocess.run([*DSIP, *verb], env=ros_env,
                                    capture_output=True, text=True, timeout=60)
            assert result.returncode == 2 and message in result.stderr, (verb, result.stderr)
            assert "Traceback" not in result.stderr
