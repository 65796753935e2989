"""Replay keeps the recorded timing: total of inter-message gaps within 5 % at rates 1 and 10.

Bags are written with known log times; the gaps are measured on the replaying side's source
timestamps (when `dsip replay` published), over >= 1 s of wall time, so that scheduler jitter
of a few ms on a busy machine stays far inside the 5 % margin.
"""

from __future__ import annotations

import itertools
import statistics
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node
from std_msgs.msg import String

from dsip_ros.bag.writer import WriterConfig
from tests.bag.util import DSIP, LineWaiter, write_string_bag

pytestmark = pytest.mark.integration


@pytest.mark.parametrize(("rate", "n", "period_s"), [(1.0, 31, 0.04), (10.0, 61, 0.2)])
def test_replay_timing_matches_the_bag(spawn, tmp_path: Path, rate: float, n: int, period_s: float) -> None:
    bag = tmp_path / f"timing_{int(rate)}"
    write_string_bag(bag, n, period_s, topic="/timing", config=WriterConfig())
    expected_s = (n - 1) * period_s / rate
    assert expected_s >= 1.0
    stamps: list[int] = []
    rclpy.init()
    node = Node("dsip_test_timing")
    try:
        def on_message(data: bytes, info: dict) -> None:
            stamps.append(info["source_timestamp"])

        node.create_subscription(String, "/timing", on_message, 50, raw=True)
        player = spawn([*DSIP, "replay", str(bag), "--rate", str(rate),
                        "--wait-for-subscribers", "30"])
        deadline = time.monotonic() + 60
        while len(stamps) < n and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        out = LineWaiter(player)
        assert player.wait(timeout=30) == 0, out.join()
    finally:
        node.destroy_node()
        rclpy.shutdown()
    assert len(stamps) == n
    measured_s = (stamps[-1] - stamps[0]) / 1e9
    assert abs(measured_s - expected_s) <= 0.05 * expected_s, (measured_s, expected_s)
    # in order, and paced: the typical (median) gap is the scheduled one (a single late message on
    # a loaded machine makes one long and one short gap, which the median ignores)
    gaps = [(b - a) / 1e9 for a, b in itertools.pairwise(stamps)]
    assert min(gaps) >= 0
    assert abs(statistics.median(gaps) - period_s / rate) <= 0.2 * period_s / rate, statistics.median(gaps)
