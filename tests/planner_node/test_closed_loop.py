"""run_closed_loop on a short libsumo run without a planner: where SUMO's outputs go."""

from __future__ import annotations

import pytest

from planner_node.closed_loop import run_closed_loop
from sim_bridge.scenario import ScenarioSpec, generate_scenario
from sim_bridge.tripinfo import summarize_tripinfo

pytest.importorskip("libsumo")


def test_output_dir_keeps_sumos_tripinfo_for_dsip_movements(tmp_path) -> None:
    files = generate_scenario(ScenarioSpec(lanes_per_direction=2, density="MaxD", duration_s=40.0),
                              cache_dir=tmp_path / "cache")
    out = tmp_path / "run" / "sumo"
    result = run_closed_loop(files, None, 40.0, output_dir=out)
    assert (out / "sumo-messages.log").is_file()
    summary = summarize_tripinfo(out / "tripinfo.xml")
    arrived = sum(m.arrived for m in summary.movements)
    assert arrived == result.metrics["vehicles_arrived"] > 0
    # the file has every vehicle that entered, with SUMO's waitingCount: stops_per_vehicle's population
    assert summary.vehicles == result.metrics["vehicles_departed"]
    assert summary.sumo_waiting_count_mean >= 0 and result.metrics["stops_per_vehicle"] >= 0
    # 4-lane MaxD: vehicles still wait to enter at 40 s, and their delay so far is in the total
    assert result.metrics["vehicles_waiting_to_enter"] > 0
    assert result.metrics["mean_total_delay_s"] > result.metrics["mean_depart_delay_s"]
