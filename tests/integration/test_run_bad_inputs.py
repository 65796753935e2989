"""Bad commands injected over DDS are rejected, counted by reason and logged; the run goes on.

The test process plays executor host 1 of 2 (the real host 0 runs as its own process next to the
bridge): it answers every step for its vehicles and, at chosen steps, sends commands with NaN/inf,
for an unknown vehicle, for a vehicle that already left, off the map, a jump of 50 m, for a wrong
step, plus an array from a host that does not exist.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import pytest
import rclpy
from dsip_msgs.msg import VehicleCommand, VehicleCommandArray, VehicleStateArray
from rclpy.node import Node

from dsip_ros import qos, topics
from dsip_ros.config import BridgeConfig, HostConfig, ScenarioChoice, bridge_param_values, ros_param_args
from vehicle_agents.assignment import host_for_vehicle, host_id

pytestmark = pytest.mark.integration

DURATION_S = 45.0


def test_bad_commands_are_rejected_counted_and_the_run_goes_on(spawn, tmp_path: Path) -> None:
    out = tmp_path / "run"
    bridge_cfg = BridgeConfig(scenario=ScenarioChoice(duration_s=DURATION_S), out_dir=out, executor_hosts=2,
                              expected_subscribers=2, settle_s=0.5, lockstep_timeout_s=0.5)
    host0 = HostConfig(host_index=0, num_hosts=2)
    spawn([sys.executable, "-m", "vehicle_agents.host", "--host-index", "0", "--num-hosts", "2",
           "--controller", host0.controller])
    bridge = spawn([sys.executable, "-m", "sim_bridge.node",
                    *ros_param_args(bridge_param_values(bridge_cfg))])

    rclpy.init()
    node = Node("dsip_test_bad_host")
    pub = node.create_publisher(VehicleCommandArray, topics.COMMANDS, qos.COMMANDS_QOS)
    seen: set[str] = set()
    injected: dict[str, int] = {}
    missed: list[str] = []

    def cmd(vid: str, step: int, mode: int = VehicleCommand.MODE_SUMO, **kw) -> VehicleCommand:
        return VehicleCommand(vehicle_id=vid, step=step, mode=mode, **kw)

    def on_states(msg: VehicleStateArray) -> None:
        k = int(msg.step)
        step = k + 1
        mine = [v for v in msg.vehicles if host_for_vehicle(v.id, 2) == 1]
        active = {v.id for v in msg.vehicles}
        cmds = [cmd(v.id, step) for v in mine]
        if mine:
            v = mine[0]
            bad = None
            traj = VehicleCommand.MODE_TRAJECTORY
            if k == 50:
                bad = ("non_finite", cmd(v.id, step, traj, x_m=math.nan, y_m=v.y_m, heading_rad=0.0))
            elif k == 60:
                bad = ("non_finite", cmd(v.id, step, traj, x_m=v.x_m, y_m=math.inf, heading_rad=0.0))
            elif k == 80:
                bad = ("off_map", cmd(v.id, step, traj, x_m=1e5, y_m=v.y_m, heading_rad=0.0))
            elif k == 90:
                bad = ("impossible_jump", cmd(v.id, step, traj, x_m=v.x_m + 50.0, y_m=v.y_m, heading_rad=0.0))
            elif k == 100:
                bad = ("wrong_step", cmd(v.id, step + 5))
            if bad is not None:
                cmds = [bad[1] if c.vehicle_id == v.id else c for c in cmds]
                injected[bad[0]] = injected.get(bad[0], 0) + 1
        if k == 70:
            cmds.append(cmd("ghost_vehicle", step, VehicleCommand.MODE_TRAJECTORY, x_m=0.0, y_m=0.0))
            injected["unknown_vehicle"] = 1
        gone = sorted(seen - active)
        if gone and "departed_vehicle" not in injected:
            cmds.append(cmd(gone[0], step))
            injected["departed_vehicle"] = 1
        seen.update(active)
        if k == 130:   # host 1 misses this step: the bridge times out, logs and releases its vehicles
            missed.extend(v.id for v in mine)
            return
        pub.publish(VehicleCommandArray(step=step, host_id=host_id(1), commands=cmds))
        if k == 120:
            pub.publish(VehicleCommandArray(step=step, host_id="intruder", commands=[cmd(mine[0].id, step)]
                                            if mine else []))

    node.create_subscription(VehicleStateArray, topics.VEHICLE_STATES, on_states, qos.STATES_QOS)
    try:
        deadline = time.monotonic() + 180
        while bridge.poll() is None and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    output = bridge.stdout.read()
    assert bridge.returncode == 0, output[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is True and m["simulated_s"] == pytest.approx(DURATION_S)
    assert set(injected) == {"non_finite", "off_map", "impossible_jump", "wrong_step", "unknown_vehicle",
                             "departed_vehicle"}, injected
    for reason, count in injected.items():
        assert m["command_rejections"].get(reason, 0) == count, (reason, m["command_rejections"])
    assert m["command_rejections_total"] == sum(injected.values())
    assert m["lockstep"]["unknown_host_arrays"] >= 1
    ls = m["lockstep"]
    assert ls["host_misses"] == {host_id(1): 1} and ls["steps_timed_out"] == 1
    assert missed and ls["vehicles_released_missing_host"] == len(missed)
    assert "lockstep miss for step 131" in output and missed[0] in output
    # each rejection is logged with the vehicle id
    assert "ghost_vehicle" in output and "impossible_jump" in output


@pytest.mark.parametrize(
    ("rule", "message"),
    [("densty:=MaxD", "unknown bridge settings: densty (did you mean density?)"),
     ("executor_hosts:=2.0", "executor_hosts must be an integer"),
     ("layout:=five", "layout must be one of 4, 6, 8")],
)
def test_the_bridge_refuses_a_misspelt_or_mistyped_parameter(spawn, tmp_path: Path, rule, message) -> None:
    """A misspelt parameter used to be ignored (the bridge ran the default scenario) and one of
    the wrong type ended in a traceback; now the bridge stops at start-up, exit code 2, naming it."""
    proc = spawn([sys.executable, "-m", "sim_bridge.node", "--ros-args", "-p", rule,
                  "-p", f"out_dir:={tmp_path}"])
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2, out
    assert message in out and "Traceback" not in out, out
