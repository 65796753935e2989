"""A query's report as JSON, what planner.json sums over the reports, the per-query log
(planner_queries.csv) and the overrun counts (planner_node.report), without ROS."""

import csv
import dataclasses
import json
import math

from planner_node.config import PlannerConfig
from planner_node.intake.confirmation import Exclusion
from planner_node.report import QUERY_COLUMNS, STAGES, PlannerStats, QueryReport


def _report(plan_id: int, latency_ms: float, cbs_ms: float = 100.0, cpu_ms: float = math.nan) -> QueryReport:
    return QueryReport(
        plan_id=plan_id, step=4 * plan_id, latency_ms=latency_ms, vehicles_active=12, vehicles_planned=10,
        excluded=(), conflicts_found=3, conflicts_resolved=2, cbs_nodes_expanded=5, low_level_calls=6,
        fallback_ids=("a",), fallbacks_total=plan_id, budget_exceeded=False, verified_conflicts=0,
        stage_ms=(("confirm", 10.0), ("windows", 5.0), ("sample", 50.0), ("cbs", cbs_ms),
                  ("fallback_verify", 60.0)), cpu_ms=cpu_ms)


def _rows(path):
    with open(path, newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_every_query_gets_a_row_with_its_stages_and_the_file_grows_with_each_write(tmp_path):
    stats = PlannerStats()
    cfg = PlannerConfig()
    stats.note_publish_ms(1.0)                 # before any query: nothing to note it on
    stats.add(_report(1, 230.04, cpu_ms=121.96))
    stats.note_publish_ms(4.26)
    stats.write(str(tmp_path), cfg)
    stats.add(_report(2, 371.0, cbs_ms=240.0))     # no publish time known
    stats.add(_report(3, 90.0))
    stats.write(str(tmp_path), cfg)
    stats.write(str(tmp_path), cfg)                                          # nothing new: no row twice
    path = tmp_path / "planner_queries.csv"
    assert path.read_text().splitlines()[0] == ",".join(QUERY_COLUMNS)
    rows = _rows(path)
    assert [r["plan_id"] for r in rows] == ["1", "2", "3"]
    first, second, _ = rows
    assert first["latency_ms"] == "230.0" and first["cpu_ms"] == "122.0" and first["publish_ms"] == "4.3"
    assert second["cpu_ms"] == "" and second["publish_ms"] == ""     # a report without a CPU time
    assert [first[f"{s}_ms"] for s in ("confirm", "windows", "sample", "cbs", "fallback_verify")] == [
        "10.0", "5.0", "50.0", "100.0", "60.0"]
    assert second["cbs_ms"] == "240.0"
    assert first["vehicles_planned"] == "10" and first["fallbacks"] == "1"


def test_a_restarted_planner_goes_on_with_the_file_and_a_foreign_file_is_replaced(tmp_path):
    cfg = PlannerConfig()
    first = PlannerStats()
    first.add(_report(1, 200.0))
    first.write(str(tmp_path), cfg)
    restarted = PlannerStats()          # a new process into the same out_dir
    restarted.add(_report(7, 210.0))
    restarted.write(str(tmp_path), cfg)
    assert [r["plan_id"] for r in _rows(tmp_path / "planner_queries.csv")] == ["1", "7"]
    other = tmp_path / "other"
    other.mkdir()
    (other / "planner_queries.csv").write_text("step,latency\n1,2\n")     # not this format
    fresh = PlannerStats()
    fresh.add(_report(1, 200.0))
    fresh.write(str(other), cfg)
    assert [r["plan_id"] for r in _rows(other / "planner_queries.csv")] == ["1"]


def test_queries_past_the_deadline_and_past_the_period_are_counted():
    stats = PlannerStats()
    for i, ms in enumerate((120.0, 349.0, 351.0, 399.0, 401.0, 650.0)):
        stats.add(_report(i + 1, ms))
    out = stats.to_json_dict(PlannerConfig(query_deadline_s=0.35))
    assert out["deadline_overruns"] == 4 and out["period_overruns"] == 2
    assert out["planner_stage_ms_p99"]["cbs"] == 100.0
    # no deadline set: nothing can overrun it, the period still can
    out = stats.to_json_dict(PlannerConfig(query_deadline_s=0.0))
    assert out["deadline_overruns"] == 0 and out["period_overruns"] == 2


def test_planning_steps_that_never_arrived_are_counted():
    """In realtime the planner keeps only the newest states (qos.LATEST_STATES_QOS): a planning
    step replaced by newer states while a query ran is skipped, and counted."""
    stats = PlannerStats()
    for step in (0, 4, 8, 16, 28, 28, 24):       # 12 missing, 20 and 24 missing; a repeat, a stale one
        stats.note_planning_step(step, 4)
    assert stats.skipped_planning_steps == 3
    assert stats.to_json_dict(PlannerConfig(lead_steps=4))["skipped_planning_steps"] == 3


# the keys of planner.json that dsip run's metrics.json, the campaign reports and the closed-loop
# summary read
READ_ELSEWHERE = ("planner_queries", "fallbacks", "fallbacks_follow", "fallbacks_stop_ladder",
                  "trajectories_planned", "diffusion_share", "planner_latency_ms", "planner_stage_ms_p50",
                  "planner_stage_ms_p99", "deadline_overruns", "period_overruns", "failed_queries",
                  "conflicts_found", "conflicts_resolved", "unresolved_vehicles",
                  "verified_conflicts_executed", "budget_exceeded_queries", "release_holds", "close_releases",
                  "lead_steps", "skipped_planning_steps", "lead_predicted_on_plan", "lead_predicted_straight",
                  "excluded_by_reason", "bad_messages", "vehicles_planned_mean", "query_deadline_s",
                  "use_cbs")


def _busy(plan_id: int) -> QueryReport:
    """A report whose every counter differs from every other."""
    counts = {f.name: 3 + k for k, f in enumerate(dataclasses.fields(QueryReport))
              if f.type == "int" and f.name not in ("plan_id", "step")}
    return dataclasses.replace(
        _report(plan_id, 40.0, cpu_ms=30.0), **{**counts, "follow_fallbacks": 1}, budget_exceeded=True,
        excluded=(Exclusion("x", "off_map"), Exclusion("y", "off_map"), Exclusion("z", "bad_route")),
        fallback_ids=("a", "b"), unresolved_ids=("b",))


def test_the_report_is_json_with_every_field():
    r = _report(1, 20.0)
    d = r.to_json_dict()
    assert set(d) == {f.name for f in dataclasses.fields(QueryReport)} | {"fallbacks"}
    json.dumps(d, allow_nan=False)              # no NaN: an unknown CPU time is null
    assert d["cpu_ms"] is None and d["stage_ms"]["cbs"] == 100.0 and d["fallback_ids"] == ["a"]
    excluded = dataclasses.replace(r, excluded=(Exclusion("x", "off_map"),)).to_json_dict()["excluded"]
    assert excluded == [{"vehicle_id": "x", "reason": "off_map"}]


def test_planner_json_sums_every_counter_of_the_reports_under_its_key():
    stats = PlannerStats()
    stats.add(_busy(1))
    stats.add(_busy(2))
    out = stats.to_json_dict(PlannerConfig())
    json.dumps(out, allow_nan=False)
    assert set(READ_ELSEWHERE) <= set(out)
    one = _busy(1)
    renamed = {"vehicles_planned": "trajectories_planned",
               "verified_conflicts": "verified_conflicts_executed", "follow_fallbacks": "fallbacks_follow",
               "lead_on_plan": "lead_predicted_on_plan", "lead_straight": "lead_predicted_straight"}
    for f in dataclasses.fields(QueryReport):
        if f.type == "int" and f.name not in ("plan_id", "step", "vehicles_active", "fallbacks_total"):
            assert out[renamed.get(f.name, f.name)] == 2 * getattr(one, f.name), f.name
    assert out["window_booked"] == 2 * one.window_booked         # the windows' counters too
    assert out["fallbacks"] == 4 and out["unresolved_vehicles"] == 2 and out["budget_exceeded_queries"] == 2
    assert out["excluded_by_reason"] == {"off_map": 4, "bad_route": 2}
    assert out["fallbacks_follow"] == 2 and out["fallbacks_stop_ladder"] == 2
    assert out["planner_queries"] == 2 and out["planner_cpu_ms"]["max"] == 30.0
    assert set(out["planner_stage_ms_p50"]) == set(STAGES)
