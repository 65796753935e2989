"""A SIGKILLed recorder leaves its complete chunks; `dsip bag recover` rebuilds a valid bag."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from std_msgs.msg import String

from dsip_ros.bag.errors import BagTruncatedError
from dsip_ros.bag.reader import BagReader
from tests.bag.util import DSIP, LineWaiter

pytestmark = pytest.mark.integration

N = 100


def test_killed_recorder_is_recovered(spawn, ros_env, tmp_path: Path) -> None:
    bag = tmp_path / "killed"
    recorder = spawn([sys.executable, "-m", "dsip_ros.bag.recorder_node", "--output", str(bag),
                      "--flush-interval", "0.2", "--topics", "/chat", "--custom", "seed=3"])
    out = LineWaiter(recorder)
    assert out.wait_for("RECORDER READY", 30), out.join(1)
    rclpy.init()
    node = Node("dsip_test_kill_pub")
    try:
        pub = node.create_publisher(String, "/chat", 100)
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert pub.get_subscription_count() > 0, "the recorder never subscribed to /chat"
        for i in range(N):
            pub.publish(String(data=f"kill test {i}"))
            time.sleep(0.01)
        pub.wait_for_all_acked()
        time.sleep(1.0)  # several flush intervals: every message is in a complete chunk
        recorder.send_signal(signal.SIGKILL)
        recorder.wait(timeout=10)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    with pytest.raises(BagTruncatedError, match="dsip bag recover"):
        BagReader(bag).open()
    result = subprocess.run([*DSIP, "bag", "recover", str(bag)],
                            env=ros_env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "recovered" in result.stdout and "valid bag" in result.stdout
    with BagReader(bag) as reader:
        datas = [m.data for m in reader.messages(["/chat"])]
        assert reader.metadata.custom == {"seed": "3"}
    assert len(datas) == N
    assert [deserialize_message(d, String).data for d in datas] == [f"kill test {i}" for i in range(N)]
    with RosbagsReader(bag) as rr:
        assert sum(1 for c, _, _ in rr.messages() if c.topic == "/chat") == N
