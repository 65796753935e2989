"""A rogue node on the domain publishes unsigned, forged, tampered, replayed and stale plans next to
the real (signed) planner: the executor host rejects every one, counts it by reason, and never
executes a rogue trajectory.

Real processes: the bridge (SUMO), one executor host verifying with the planner's public key, the
test-only fake planner signing with the private key; the rogue is this test process.
"""

from __future__ import annotations

import json
import signal
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from dsip_msgs.msg import Plan, VehicleCommandArray, VehicleStateArray
from rclpy.node import Node

from dsip_ros import qos, topics, wire
from dsip_ros import types as t
from dsip_ros.config import BridgeConfig, ScenarioChoice, bridge_param_values, ros_param_args
from dsip_ros.signing import PlanSigner, generate_key_pair, signature_slot

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
DURATION_S = 20.0
ROGUE_PLAN_ID = 10**6


def _rogue_plan(msg: VehicleStateArray) -> bytes:
    """Unsigned plan bytes that would pull every vehicle 3 m sideways, stamped with the states' time."""
    now = msg.header.stamp.sec + msg.header.stamp.nanosec / 1e9
    trajs = tuple(t.Trajectory(
        vehicle_id=v.id, plan_id=ROGUE_PLAN_ID, start_time_s=now, time_step_s=0.1,
        points_xy_m=np.column_stack([np.full(20, v.x_m), np.full(20, v.y_m + 3.0)]),
        valid_until_s=now + 2.0) for v in msg.vehicles)
    return wire.encode_plan(t.Plan(plan_id=ROGUE_PLAN_ID, step=int(msg.step), time_s=now, trajectories=trajs))


def test_forged_unsigned_and_replayed_plans_are_all_rejected_and_counted(spawn, tmp_path: Path) -> None:
    private, public = generate_key_pair(tmp_path / "keys")
    rogue_key, _ = generate_key_pair(tmp_path / "rogue_keys")
    out = tmp_path / "run"
    out.mkdir()
    stats_file = out / "executor_host_0.json"
    bridge_cfg = BridgeConfig(scenario=ScenarioChoice(controller="dsip", duration_s=DURATION_S), out_dir=out,
                              expected_subscribers=3, settle_s=0.5, lockstep_timeout_s=5.0)
    sim_time = ["--ros-args", "-p", "use_sim_time:=true"]
    host = spawn([sys.executable, "-m", "vehicle_agents.host", "--controller", "dsip", "--verify-key",
                  str(public), "--plan-wait-s", "4.0", "--stats-file", str(stats_file), *sim_time])
    bridge = spawn([sys.executable, "-m", "sim_bridge.node",
                    *ros_param_args(bridge_param_values(bridge_cfg))])
    spawn([sys.executable, str(REPO / "tests" / "helpers" / "fake_planner.py"), *sim_time,
           "-p", f"signing_key_file:={private}"])

    rclpy.init()
    node = Node("dsip_test_rogue")
    pub = node.create_publisher(Plan, topics.PLAN, qos.PLAN_QOS)
    legit: dict[int, bytes] = {}            # captured signed plans by step
    sent: dict[str, int] = {}
    commanded_plan_ids: set[int] = set()
    rogue_signer = PlanSigner.from_file(rogue_key)

    def send(reason: str, data: bytes) -> None:
        pub.publish(data)
        sent[reason] = sent.get(reason, 0) + 1

    def on_plan(data: bytes) -> None:
        slot = signature_slot(data)
        if slot.plan_id != ROGUE_PLAN_ID and slot.signature:
            legit.setdefault(slot.step, data)

    start: list[int] = []       # the first step at which the host's plan reader has matched ours

    def on_states(msg: VehicleStateArray) -> None:
        k = int(msg.step)
        if not start:
            # readers of the plan topic: the bridge, the host and this node's own; a message sent
            # before the host's reader matched would never reach it
            if pub.get_subscription_count() < 3:
                return
            start.append(k)
        k -= start[0]
        older = sorted(step for step in legit if step < int(msg.step) - 4)
        if k == 10:
            send("unsigned", _rogue_plan(msg))
        elif k == 30:
            send("forged", rogue_signer.sign(_rogue_plan(msg)))        # another key
        elif k == 50 and legit:
            tampered = bytearray(legit[max(legit)])
            tampered[-12] ^= 0x40                                      # inside the last trajectory
            send("forged", bytes(tampered))
        elif k == 70 and older:
            send("replayed", legit[older[-1]])     # older than the plan the host took since
        elif k == 90 and legit:
            data = legit[max(legit)]
            slot = signature_slot(data)
            cut = (data[:slot.length_offset] + (32).to_bytes(4, "little") + slot.signature[:32]
                   + data[slot.end_offset:])
            send("forged", cut)
        elif k == 130 and older:
            send("stale", legit[older[0]])          # several seconds old

    def on_commands(msg: VehicleCommandArray) -> None:
        commanded_plan_ids.update(int(c.plan_id) for c in msg.commands)

    node.create_subscription(Plan, topics.PLAN, on_plan, qos.PLAN_READER_QOS, raw=True)
    node.create_subscription(VehicleStateArray, topics.VEHICLE_STATES, on_states, qos.STATES_QOS)
    node.create_subscription(VehicleCommandArray, topics.COMMANDS, on_commands, qos.COMMANDS_QOS)
    try:
        deadline = time.monotonic() + 240
        while bridge.poll() is None and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    output = bridge.stdout.read()
    assert bridge.returncode == 0, output[-3000:]
    host.send_signal(signal.SIGINT)
    host_output = host.communicate(timeout=30)[0]
    stats = json.loads(stats_file.read_text())

    assert sent == {"unsigned": 1, "forged": 3, "replayed": 1, "stale": 1}, sent
    assert stats["plan_rejections"] == sent, (stats["plan_rejections"], host_output[-2000:])
    # every real plan was verified and taken; no rogue trajectory was ever executed
    assert stats["plans_verified"] >= DURATION_S / 0.4 - 2
    assert stats["trajectory_commands"] > 0
    assert ROGUE_PLAN_ID not in commanded_plan_ids and commanded_plan_ids
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is True and m["command_rejections_total"] == 0
