"""`dsip replay --with-planner` re-plans a bag's states with a fresh planner process and records
the result. The real planner (dsip-planner) is another helper's; a stand-in node that answers
every states message stands in for it here (tests/bag/replan_helper.py)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import String

from dsip_ros import topics
from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.reader import BagReader
from dsip_ros.bag.writer import BagWriter
from dsip_ros.conversions import snapshot_to_msg
from dsip_ros.types import StateSnapshot, VehicleState
from tests.bag.util import DSIP, T0_NS

pytestmark = pytest.mark.integration

HELPER = Path(__file__).resolve().parents[1] / "bag" / "replan_helper.py"
STEPS = 12


def _states_bag(path: Path) -> None:
    with BagWriter(path, custom_data={"controller": "dsip"}) as w:
        w.add_topic(TopicInfo(topics.VEHICLE_STATES, "dsip_msgs/msg/VehicleStateArray"))
        for step in range(STEPS):
            vehicles = tuple(VehicleState(id=f"v{i}", x_m=float(step + i), y_m=0.0, heading_rad=0.0,
                                          speed_mps=1.0, accel_mps2=0.0, lane_id="l", route_edges=("e",))
                             for i in range(step % 3 + 1))
            snap = StateSnapshot(step=step, time_s=0.1 * step, step_length_s=0.1, vehicles=vehicles)
            w.write(topics.VEHICLE_STATES, serialize_message(snapshot_to_msg(snap)),
                    T0_NS + step * 50_000_000)


def test_with_planner_records_the_new_plans(ros_env, tmp_path: Path) -> None:
    bag, out = tmp_path / "in", tmp_path / "replanned"
    _states_bag(bag)
    result = subprocess.run(
        [*DSIP, "replay", str(bag), "--with-planner", "--planner-cmd", f"{sys.executable} {HELPER}",
         "--output", str(out), "--settle", "1.5"],
        env=ros_env, capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 0, result.stderr
    with BagReader(out) as reader:
        answers = [deserialize_message(m.data, String).data for m in reader.messages(["/replan_test"])]
        replayed = reader.metadata.topic(topics.VEHICLE_STATES).message_count
    assert answers == [f"step {s} vehicles {s % 3 + 1}" for s in range(STEPS)]
    assert replayed == STEPS
