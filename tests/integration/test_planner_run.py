"""`dsip run --controller dsip` end to end with the real planner process (bridge, executor host,
dsip-planner over DDS, lockstep): every planning step gets its plan, every fallback is counted, the
executed motion keeps the 1.5 m gap.

The planner loads a tiny UNTRAINED profile prior (through its ``profile_checkpoint`` parameter), so
many of its samples fail validation and the safe-by-construction fallback drives those vehicles:
this test is about the deployment and the safety layer, not about the learned prior's quality
(docs/planner.md reports the runs with the shipped prior)."""

from __future__ import annotations

import pytest

from dsip_ros.commands.run import launch
from dsip_ros.config import RunConfig, ScenarioChoice
from tests.integration.test_planner_node import _tiny_checkpoint

pytestmark = pytest.mark.integration

DURATION_S = 25.0


@pytest.fixture(scope="module")
def fallback_run(tmp_path_factory: pytest.TempPathFactory, dds_environment) -> dict:
    tmp_path = tmp_path_factory.mktemp("planner_run")
    ckpt = _tiny_checkpoint(tmp_path / "tiny.pt")
    # the parameters go the way `dsip run --planner-param` sends them
    cfg = RunConfig(scenario=ScenarioChoice(layout=4, density="MedD", controller="dsip", seed=1,
                                            duration_s=DURATION_S),
                    out_dir=tmp_path / "run", lockstep_timeout_s=30.0, progress=False,
                    # CBS bounded by its expansions only: the same plans on any machine, at any load
                    planner_params=(("profile_checkpoint", str(ckpt)), ("denoise_steps", 2),
                                    ("cbs_deterministic", True)))
    return launch(cfg).metrics


def test_dsip_run_with_the_real_planner_plans_every_period_and_counts_fallbacks(fallback_run: dict) -> None:
    m = fallback_run
    assert m["completed"] is True
    steps = round(DURATION_S / 0.1)
    assert m["lockstep"]["plan_misses"] == 0 and m["lockstep"]["host_misses_total"] == 0
    assert m["planner_queries"] == steps // 4
    assert m["command_rejections_total"] == 0, m["command_rejections"]
    assert m["vehicles_departed"] > 20
    planner = m["planner"]
    assert planner["planner_queries"] == m["planner_queries"]
    assert planner["fallbacks"] == m["fallbacks"] > 0
    assert planner["failed_queries"] == 0
    assert set(m["planner_latency_ms"]) == {"p50", "p95", "p99", "max"}
    assert m["mean_speed_mps"] > 3.0


# Was an expected failure until the executor withdrew trajectories that a newer plan leaves out, a
# released vehicle kept its executed speed, the conflict allowance stopped ratcheting below 1.5 m
# and the deceleration metric stopped reading SUMO's clamped internal-lane speed as braking.
def test_dsip_run_keeps_gaps_above_1_5_m_and_no_abrupt_decelerations(fallback_run: dict) -> None:
    assert fallback_run["gap_violations"] == 0, fallback_run["min_gap_m"]
    assert fallback_run["abrupt_decelerations"] == 0


@pytest.mark.xfail(reason="known defect: with the windows planner, realtime plan switches brake "
                          "hard (11-27 abrupt decelerations in 40 s) when the query is slow; "
                          "README, Limitations", strict=False)
def test_dsip_in_realtime_plans_ahead_and_switches_plans_without_jumps(
        tmp_path_factory: pytest.TempPathFactory, dds_environment) -> None:
    """In realtime the simulation goes on during a query. A plan that started at
    the states it was planned from would reach the executors steps later, so every switch would move
    the vehicles by the distance between two plans. So the planner plans from where the vehicles
    will be one period on (lead_steps, which dsip run sets in realtime) and the executors switch
    at that time. With the shipped prior, this run (40 s, seed 1, dev box) gave 0 gap violations
    and 1 abrupt deceleration. Predicting the vehicles SUMO drives until their
    first plan with their last acceleration (one step's random dawdle extrapolated over the lead)
    gave 33, as their first planned step was a speed jump; they are predicted as
    SUMO's Krauss drives them (planner_node/intake/lead.py). With lead_steps 0 it gave 312-332 abrupt
    decelerations and a gap of 1.33 m, and 60 s at seed 0 gave 2298 commands rejected as
    impossible jumps and 663 gap violations. The bound of 10 sits 3 times below the old
    predictor's 33 and well above this run's 1 (0 in 60 s at seed 0)."""
    import json

    tmp_path = tmp_path_factory.mktemp("planner_realtime")
    cfg = RunConfig(scenario=ScenarioChoice(layout=4, density="MedD", controller="dsip", seed=1,
                                            duration_s=40.0),
                    out_dir=tmp_path / "run", sync="realtime", progress=False)
    m = launch(cfg).metrics
    assert m["completed"] is True and m["vehicles_departed"] > 50
    assert m["command_rejections_total"] == 0, m["command_rejections"]
    assert m["gap_violations"] == 0, m["min_gap_m"]
    assert m["abrupt_decelerations"] < 10, m["abrupt_deceleration_events"][:20]
    planner = m["planner"]
    assert planner["lead_steps"] == 4 and planner["failed_queries"] == 0
    assert planner["lead_predicted_on_plan"] > planner["lead_predicted_straight"] > 0
    recorded = json.loads((cfg.out_dir / "run_config.json").read_text())["planner_params"]
    assert recorded == {"lead_steps": 4, "query_deadline_s": 0.25}
    assert planner["query_deadline_s"] == 0.25
    host = json.loads((cfg.out_dir / "executor_host_0.json").read_text())
    assert host["trajectory_commands"] > 0 and "late_switches" in host
    # metrics.json adds the hosts' counters up (the summary table shows late switches from them)
    assert m["executors"]["hosts"] == 1 and m["executors"]["unreadable"] == []
    assert m["executors"]["late_switches"] == host["late_switches"]
    assert m["executors"]["fallbacks"] == host["fallbacks"]
