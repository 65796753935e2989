"""`dsip run --controller dsip` end to end with the real planner process (bridge, executor host,
dsip-planner over DDS, lockstep): every planning step gets its plan, every fallback is counted, the
executed motion keeps the 1.5 m gap.

The planner loads a tiny UNTRAINED checkpoint (through its ``checkpoint`` parameter) with sample
refinement off, so nearly all of its samples fail validation and the safe-by-construction fallback
drives the vehicles: this test is about the deployment and the safety layer, not about the learned
prior's quality (docs/planner.md reports the runs with the shipped prior)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from dsip_ros.commands.run import launch
from dsip_ros.config import RunConfig, ScenarioChoice
from tests.integration.test_planner_node import _tiny_checkpoint

pytestmark = pytest.mark.integration

DURATION_S = 25.0


def test_dsip_run_with_the_real_planner_is_safe_and_counts_fallbacks(tmp_path: Path) -> None:
    ckpt = _tiny_checkpoint(tmp_path / "tiny.pt")
    cfg = RunConfig(scenario=ScenarioChoice(layout=4, density="MedD", controller="dsip", seed=1,
                                            duration_s=DURATION_S),
                    out_dir=tmp_path / "run", lockstep_timeout_s=30.0, progress=False)
    argv = (sys.executable, "-m", "planner_node.node", "--ros-args", "-p", f"checkpoint:={ckpt}",
            "-p", "denoise_steps:=2", "-p", "refine_samples:=false", "--")
    m = launch(cfg, planner_argv=argv).metrics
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
    # the safety layer: no executed gap below 1.5 m, no deceleration beyond 9 m/s^2
    assert m["gap_violations"] == 0, m["min_gap_m"]
    assert m["abrupt_decelerations"] == 0
    assert m["mean_speed_mps"] > 3.0
