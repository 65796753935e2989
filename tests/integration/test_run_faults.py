"""`dsip run` under injected faults with the real planner: safe (no gap below 1.5 m, no SUMO
collision), every fault and fallback counted, the faults recorded in run_config.json and the bag."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from dsip_ros.commands.run import launch
from dsip_ros.config import RunConfig, ScenarioChoice
from dsip_ros.faults import parse_faults

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_thirty_percent_plan_loss_stays_safe_and_is_counted(tmp_path: Path) -> None:
    duration_s = 30.0
    cfg = RunConfig(scenario=ScenarioChoice(controller="dsip", duration_s=duration_s),
                    out_dir=tmp_path / "loss",
                    progress=False, record=True, lockstep_timeout_s=10.0,
                    faults=parse_faults(["plan@executor:drop=0.3"], run_seed=0))
    m = launch(cfg).metrics
    assert m["completed"] is True and m["vehicles_departed"] > 20
    assert m["gap_violations"] == 0 and m["sumo_collisions"] == 0, (m["min_gap_m"], m["sumo_collisions"])
    ex = m["executors"]
    (link,) = ex["plan_link_faults"]
    assert link["spec"] == "plan@executor:drop=0.3,seed=0"
    assert 0.15 * link["offered"] <= link["dropped"] <= 0.45 * link["offered"]
    # the plans that got through were signed, verified and taken; the others were missed, not forged
    assert m["plan_signing"] is True and ex["plan_rejections"] == {}
    assert ex["plans_verified"] == link["delivered"]
    # two plans lost in a row leave the host without a fresh plan: its vehicles keep their last
    # verified trajectories, counted per reason and vehicle
    deg = ex["degradation"]
    assert deg["degraded_steps"] > 0 and deg["commands"].get("degraded_follow", 0) > 0
    assert deg["vehicles_degraded"] > 0
    host = json.loads((cfg.out_dir / "executor_host_0.json").read_text())
    per_vehicle = host["degradation"]["per_vehicle"]
    assert sum(sum(c.values()) for c in per_vehicle.values()) == sum(deg["commands"].values())
    # recorded: the run's settings and the bag's metadata name the fault
    assert json.loads((cfg.out_dir / "run_config.json").read_text())["faults"] == [link["spec"]]
    meta = (cfg.out_dir / "bag" / "metadata.yaml").read_text()
    assert "plan@executor:drop=0.3,seed=0" in meta and "plan_signing" in meta


def test_a_killed_planner_is_restarted_and_takes_over_within_a_second(tmp_path: Path) -> None:
    cfg = RunConfig(scenario=ScenarioChoice(controller="dsip", duration_s=25.0), out_dir=tmp_path / "kill",
                    progress=False, lockstep_timeout_s=10.0,
                    faults=parse_faults(["kill-planner@10"], run_seed=0))
    m = launch(cfg).metrics
    assert m["completed"] is True
    assert m["gap_violations"] == 0 and m["sumo_collisions"] == 0
    (kill,) = m["faults"]["kills"]
    assert kill["child"] == "planner" and kill["killed_at_sim_s"] >= 10.0
    first, restarted = m["faults"]["planner_first_plans"]
    # the restarted planner's plans are newer than the killed one's, signed, and taken
    assert restarted["plan_id"] > first["plan_id"] and restarted["signed"] is True
    assert restarted["after_first_states_ms"] < 1000.0
    assert m["executors"]["plan_rejections"] == {}
    assert "restarted by the launcher" in (cfg.out_dir / "logs" / "planner.log").read_text()


def test_a_delayed_plan_link_gets_a_planner_lead_that_covers_it(tmp_path: Path) -> None:
    """300 +- 100 ms of link delay and no planner parameters: dsip run gives the planner a lead of
    4 steps, so every plan reaches the executors before its start and none is taken late."""
    cfg = RunConfig(scenario=ScenarioChoice(controller="dsip", duration_s=25.0), out_dir=tmp_path / "delay",
                    progress=False, lockstep_timeout_s=10.0,
                    faults=parse_faults(["plan@executor:delay=300~100"], run_seed=0))
    m = launch(cfg).metrics
    assert m["completed"] is True and m["vehicles_departed"] > 10
    assert json.loads((cfg.out_dir / "run_config.json").read_text())["planner_params"] == {"lead_steps": 4}
    assert m["gap_violations"] == 0 and m["sumo_collisions"] == 0, (m["min_gap_m"], m["sumo_collisions"])
    ex = m["executors"]
    (link,) = ex["plan_link_faults"]
    assert link["delayed"] > 0
    assert ex["late_switches"] == 0 and ex["late_plans_refused"] == 0
