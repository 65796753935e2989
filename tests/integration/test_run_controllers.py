"""`dsip run` end to end through the real processes: one short run per controller, sane metrics,
the executor path (trajectory -> moveToXY) with the test-only fake planner, malformed plans, and
lockstep determinism."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from dsip_ros.commands.run import launch
from dsip_ros.config import RunConfig, ScenarioChoice
from dsip_ros.provenance import source_revision

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
# the `dsip` entry point (not `python -m dsip_ros.cli`, whose __main__ copy of CliError is a different class)
DSIP = (sys.executable, "-c", "from dsip_ros.cli import main; raise SystemExit(main())")
FAKE_PLANNER = (sys.executable, str(REPO / "tests" / "helpers" / "fake_planner.py"))
WALL_FIELDS = {"wall_time_s", "real_time_factor", "lockstep_wait_wall_s", "peak_rss_mb_all_children"}


def dsip_run(out: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*DSIP, "run", "--out", str(out), "--no-progress", *args],
        cwd=REPO, capture_output=True, text=True, timeout=timeout, check=False,
    )


def host_stats(out: Path, i: int = 0) -> dict:
    return json.loads((out / f"executor_host_{i}.json").read_text())


def check_sane(m: dict, duration_s: float) -> None:
    assert m["completed"] is True
    assert m["simulated_s"] == pytest.approx(duration_s)
    assert m["vehicles_departed"] > 20
    assert 0 <= m["vehicles_arrived"] <= m["vehicles_departed"]
    assert 0.0 < m["mean_speed_mps"] <= 13.89 + 0.5
    assert m["mean_time_loss_s"] >= 0.0
    assert m["command_rejections_total"] == 0, m["command_rejections"]
    ls = m["lockstep"]
    assert ls["host_misses_total"] == 0 and ls["plan_misses"] == 0 and ls["steps"] == round(duration_s / 0.1)
    assert m["commands_applied"] > 0


@pytest.mark.parametrize("controller", ["fixed-time", "sumo-unregulated", "max-pressure"])
def test_run_per_non_planner_controller(tmp_path: Path, controller: str) -> None:
    out = tmp_path / controller
    proc = dsip_run(out, "--controller", controller, "--duration", "40", "--density", "MedD", "--json")
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads(proc.stdout)
    assert m == json.loads((out / "metrics.json").read_text())
    check_sane(m, 40.0)
    # the run names the commit it came from (this checkout's), for tables built from old and new rows
    assert json.loads((out / "run_config.json").read_text())["source_revision"] == source_revision()
    assert m["controller"] == controller and m["layout"] == 4 and m["density"] == "MedD"
    if controller == "fixed-time":
        assert m["gap_violations"] == 0, "fixed-time signals at MedD must not produce gaps below 1.5 m"
    stats = host_stats(out)
    # non-planner controllers: every command is a MODE_SUMO hand-back with reason "controller"
    assert stats["trajectory_commands"] == 0 and stats["fallbacks"] == {"controller": stats["commands"]}
    # one vehicle node per vehicle that appeared in the states
    assert stats["nodes_created"] >= m["vehicles_departed"] - 1
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert rows[0].startswith("time_s,") and len(rows) == 1 + 4


def test_the_demand_scale_reaches_the_bridge_and_is_recorded(tmp_path: Path) -> None:
    out = tmp_path / "half"
    proc = dsip_run(out, "--controller", "fixed-time", "--duration", "40", "--demand-scale", "0.5",
                    "--demand-reading", "lanes-per-movement", "--json")
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads(proc.stdout)
    assert (m["demand_scale"], m["demand_reading"]) == (0.5, "lanes-per-movement")
    config = json.loads((out / "run_config.json").read_text())
    assert (config["demand_scale"], config["demand_reading"]) == (0.5, "lanes-per-movement")
    # 4-lane MedD read per movement, halved: 4 x (384 + 768 + 384) / 2 veh/h, about 34 in 40 s
    assert 15 <= m["vehicles_departed"] <= 50


def test_dsip_path_with_fake_planner_moves_vehicles_by_trajectory(tmp_path: Path) -> None:
    cfg = RunConfig(scenario=ScenarioChoice(controller="dsip", duration_s=30.0), out_dir=tmp_path / "d",
                    progress=False)
    m = launch(cfg, planner_argv=FAKE_PLANNER).metrics
    check_sane(m, 30.0)
    assert m["planner_queries"] >= 70 and m["planner_latency_ms"]["p50"] > 0
    stats = host_stats(cfg.out_dir)
    assert stats["trajectory_commands"] > 0.5 * stats["commands"], stats
    assert stats["plans_received"] >= 70 and stats["plan_waits_timed_out"] == 0
    # executed motion follows the trajectories: vehicles move near the speed limit on free roads
    assert m["mean_speed_mps"] > 10.0


def test_malformed_plans_are_rejected_and_the_run_goes_on(tmp_path: Path) -> None:
    cfg = RunConfig(scenario=ScenarioChoice(controller="dsip", duration_s=15.0), out_dir=tmp_path / "bad",
                    progress=False)
    m = launch(cfg, planner_argv=(*FAKE_PLANNER, "--malformed")).metrics
    assert m["completed"] is True and m["command_rejections_total"] == 0
    stats = host_stats(cfg.out_dir)
    assert stats["trajectory_commands"] == 0, "a malformed trajectory must never be executed"
    assert stats["trajectories_rejected"] > 0          # unreadable (mixed optional fields)
    assert stats["fallbacks"].get("malformed", 0) > 0  # readable but not executable (NaN, dt = 0, 1 point)


def test_lockstep_is_deterministic_and_independent_of_host_count(tmp_path: Path) -> None:
    results = []
    for i, hosts in enumerate((1, 1, 2)):
        cfg = RunConfig(scenario=ScenarioChoice(controller="dsip", duration_s=20.0, seed=3),
                        out_dir=tmp_path / f"r{i}", executor_hosts=hosts, progress=False)
        m = launch(cfg, planner_argv=FAKE_PLANNER).metrics
        results.append({k: v for k, v in m.items() if k not in WALL_FIELDS and k != "executor_hosts"})
        assert m["lockstep"]["host_misses_total"] == 0
    assert results[0]["commands_applied"] > 0
    for k in results[0]:
        if k == "planner_latency_ms":
            continue
        assert results[0][k] == results[1][k], f"{k} differs between identical runs"
    def host_independent(r: dict) -> dict:
        return {k: v for k, v in r.items() if k not in ("planner_latency_ms", "lockstep", "executors")}

    assert host_independent(results[0]) == host_independent(results[2])
    # the hosts' counters added up: the same commands and fallbacks, whatever the number of hosts
    # (each host answers every step and receives and verifies every plan)
    per_host = ("hosts", "steps_answered", "plans_received", "plans_verified")
    one, two = results[0]["executors"], results[2]["executors"]
    assert (one["hosts"], two["hosts"]) == (1, 2) and two["steps_answered"] == 2 * one["steps_answered"]
    assert one["trajectory_commands"] > 0
    def summed(e: dict) -> dict:
        return {k: v for k, v in e.items() if k not in per_host}

    assert summed(one) == summed(two)


def test_record_puts_every_step_into_the_bag(tmp_path: Path) -> None:
    import yaml

    from dsip_ros.commands.run import RECORDER_MODULE, available

    if not available(RECORDER_MODULE):
        pytest.skip("the recorder node is not part of this installation")
    out = tmp_path / "rec"
    proc = dsip_run(out, "--controller", "fixed-time", "--duration", "10", "--record")
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts["/dsip/vehicle_states"] == 100 and counts["/clock"] == 100
    assert counts["/dsip/commands"] == 100 and "/dsip/map" in counts
    # (the map's count is not asserted: when the recorder first sees /dsip/map through a subscriber
    # it subscribes volatile and misses the transient-local sample; reported to the recorder's owner)
    custom = meta.get("custom_data") or {}
    assert custom.get("controller") == "fixed-time" and custom.get("seed") == "0"


def test_dsip_with_the_real_planner(tmp_path: Path) -> None:
    from dsip_ros.commands.run import planner_ready

    if not planner_ready():
        pytest.skip("the planner node or its trained prior is not part of this installation")
    out = tmp_path / "dsip"
    proc = dsip_run(out, "--controller", "dsip", "--duration", "20", "--json")
    assert proc.returncode == 0, proc.stderr[-3000:]
    m = json.loads(proc.stdout)
    check_sane(m, 20.0)
    assert m["controller"] == "dsip" and m["planner_queries"] == 50   # steps 4, 8, ..., 200
    assert m["planner_latency_ms"]["p50"] > 0
    stats = host_stats(out)
    assert stats["trajectory_commands"] > 0.5 * stats["commands"], stats
