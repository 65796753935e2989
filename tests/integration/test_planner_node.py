"""dsip-planner as a real process over DDS: plans every 4th states step, reports bad states in its
status and keeps planning the others, resumes after a restart, writes planner.json on SIGINT.

The node loads a tiny untrained profile prior written by the test (plan QUALITY is not under test
here, the node's behaviour is), through the same ``profile_checkpoint`` parameter users have."""

from __future__ import annotations

import dataclasses
import json
import math
import signal
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

torch = pytest.importorskip("torch")


def _tiny_checkpoint(path: Path) -> Path:
    """An untrained profile prior (a small denoiser, the normaliser of 2000 training profiles)."""
    from planner_node.sampling.checkpoint import ProfilePrior, save_profile_prior
    from planner_node.sampling.data import generate_profiles
    from planner_node.sampling.diffusion import NoiseSchedule
    from planner_node.sampling.model import ProfileDenoiser, ProfileDenoiserConfig
    from planner_node.sampling.representation import ControlNormaliser, ProfileSpec

    torch.manual_seed(0)
    spec = ProfileSpec()
    model = ProfileDenoiser(ProfileDenoiserConfig(width=32, depth=1, num_train_timesteps=100)).eval()
    normaliser = ControlNormaliser.fit(generate_profiles(2000, 0, spec).ctrl)
    return save_profile_prior(path, ProfilePrior(model=model, normaliser=normaliser, spec=spec,
                                                 schedule=NoiseSchedule(num_train_timesteps=100)))


def _planner_argv(ckpt: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "planner_node.node", "--ros-args", "-p", f"profile_checkpoint:={ckpt}",
            "-p", f"out_dir:={out}", "-p", "cbs_budget_s:=0.2", "-p", "denoise_steps:=2"]


def test_planner_node_plans_reports_and_restarts(tmp_path: Path, spawn) -> None:
    import rclpy
    from dsip_msgs.msg import IntersectionMap, Plan, PlannerStatus, VehicleStateArray

    from dsip_ros import conversions, qos, topics
    from tests.planner_node.planner_doubles import crossing_map, snapshot, south, west

    ckpt = _tiny_checkpoint(tmp_path / "tiny.pt")
    proc = spawn(_planner_argv(ckpt, tmp_path))
    rclpy.init()
    node = rclpy.create_node("planner_test_driver")
    plans: list = []
    statuses: list = []
    try:
        map_pub = node.create_publisher(IntersectionMap, topics.MAP, qos.MAP_QOS)
        states_pub = node.create_publisher(VehicleStateArray, topics.VEHICLE_STATES, qos.STATES_QOS)
        node.create_subscription(Plan, topics.PLAN, plans.append, qos.PLAN_READER_QOS)
        node.create_subscription(PlannerStatus, topics.PLANNER_STATUS, statuses.append, qos.STATUS_QOS)
        map_pub.publish(conversions.map_to_msg(crossing_map()))

        def spin_until(cond, timeout=60.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end and not cond():
                rclpy.spin_once(node, timeout_sec=0.05)
                assert proc.poll() is None, proc.stdout.read()[-3000:]
            return cond()

        assert spin_until(lambda: states_pub.get_subscription_count() >= 1), "planner never subscribed"
        time.sleep(0.5)  # let the latched map arrive before the first states
        bad = dataclasses.replace(south("broken", -40.0), x_m=math.nan)
        for step in (0, 1, 2, 3, 4):
            states_pub.publish(conversions.snapshot_to_msg(
                snapshot(west("a", -30.0 + step), south("b", -60.0), bad, step=step)))
        assert spin_until(lambda: len(plans) >= 2 and len(statuses) >= 2)
        spin_until(lambda: False, timeout=1.0)     # nothing else may arrive
        assert [p.step for p in plans] == [0, 4], "one plan per 4th step, stamped with that step"
        assert {tr.vehicle_id for tr in plans[0].trajectories} == {"a", "b"}
        st = statuses[0]
        assert st.vehicles_active == 3 and st.vehicles_planned == 2 and list(st.excluded_ids) == ["broken"]
        assert st.query_latency_ms > 0
        tr = conversions.trajectory_from_msg(plans[0].trajectories[0])
        assert tr.num_points == 64 and tr.start_time_s == pytest.approx(0.0)
        assert (st.header.stamp.sec, st.header.stamp.nanosec, st.header.frame_id) == (0, 0, "map")
        assert statuses[1].header.stamp.nanosec == 400_000_000      # the states' stamp (step 4)

        # broken bytes (the node reads the states' CDR itself): counted, never a crash; a planning
        # step whose header is readable but whose body is not still gets its (empty) plan
        from dsip_ros import wire

        plans.clear()
        states_pub.publish(b"\x07\x07\x00\x00 not a states message")
        good = wire.encode_states(snapshot(west("a", -20.0), south("b", -50.0), step=12))
        states_pub.publish(good[:60])
        assert spin_until(lambda: len(plans) >= 1)
        assert plans[0].step == 12 and len(plans[0].trajectories) == 0
        states_pub.publish(good)       # and the next good states are planned (the same step, again)
        assert spin_until(lambda: len(plans) >= 2)
        assert plans[1].step == 12 and {t.vehicle_id for t in plans[1].trajectories} == {"a", "b"}

        # restart mid-run: the new process resumes with the next states message (map is latched)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        first = json.loads((tmp_path / "planner.json").read_text())
        assert first["planner_queries"] == 3 and first["excluded_by_reason"] == {"non_finite_state": 2}
        assert first["bad_messages"] == 2
        queries = (tmp_path / "planner_queries.csv").read_text().splitlines()
        assert len(queries) == 1 + 3 and queries[0].startswith("plan_id,step,vehicles_planned,latency_ms")
        assert [row.split(",")[1] for row in queries[1:]] == ["0", "4", "12"]
        assert set(first["planner_latency_ms"]) == {"p50", "p95", "p99", "max"}
        stages = first["planner_stage_ms_p50"]
        assert {"confirm", "windows", "sample", "cbs", "fallback_verify"} == set(stages)
        assert all(0 <= ms <= first["planner_latency_ms"]["max"] for ms in stages.values())
        proc = spawn(_planner_argv(ckpt, tmp_path))
        assert spin_until(lambda: states_pub.get_subscription_count() >= 1)
        time.sleep(0.5)
        plans.clear()
        states_pub.publish(conversions.snapshot_to_msg(snapshot(west("a", -20.0), step=8)))
        assert spin_until(lambda: len(plans) >= 1)
        assert plans[0].step == 8 and [t.vehicle_id for t in plans[0].trajectories] == ["a"]
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        # the restarted planner went on with its predecessor's per-query log
        queries = (tmp_path / "planner_queries.csv").read_text().splitlines()
        assert [row.split(",")[1] for row in queries[1:]] == ["0", "4", "12", "8"]
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


@pytest.mark.parametrize(
    ("rule", "message"),
    [("use_cb:=false", "unknown planner parameter use_cb (did you mean use_cbs?)"),
     ("torch_threads:=2.0", "planner parameter torch_threads takes an integer"),
     ("profile_checkpoint:=", "cannot start")],
)
def test_planner_node_refuses_a_misspelt_mistyped_or_unparsable_parameter(spawn, rule, message) -> None:
    """A parameter the planner does not have used to be ignored (the run went on with the
    default); one of the wrong type ended in a traceback. Both now end the node at start-up
    with exit code 2 and a message naming the parameter."""
    proc = spawn([sys.executable, "-m", "planner_node.node", "--ros-args", "-p", rule])
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 2, out
    assert message in out and "Traceback" not in out, out
