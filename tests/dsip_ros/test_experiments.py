"""`dsip experiments` row planning and the table built from existing rows (no run started)."""

from __future__ import annotations

import json
from pathlib import Path

from dsip_ros import cli


def _metrics(time_loss: float) -> dict:
    return {
        "mean_time_loss_s": time_loss, "mean_depart_delay_s": 1.0, "mean_speed_mps": 9.5,
        "throughput_veh_per_h": 1200.0, "gap_violations": 0, "abrupt_decelerations": 0,
        "stops_per_vehicle": 1.25, "never_stopped_share": 0.4,
        "planner_latency_ms": {"p50": 10.0, "p95": 20.0, "p99": 30.0, "max": 40.0}, "fallbacks": 3,
        "planner_queries": 10,
    }


def test_dry_run_lists_every_row(capsys) -> None:
    assert cli.main(["experiments", "--layouts", "4", "8", "--densities", "MedD", "--seeds", "0",
                     "--ablations", "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    # dsip + fixed-time per setting, then the ablation at 4-lane MedD and at 8-lane MaxD (the default)
    assert len(lines) == 2 * 2 + 2
    assert "layout 4 MedD seed 0 dsip-no-cbs use_cbs:=false" in lines
    assert "layout 8 MaxD seed 0 dsip-no-cbs use_cbs:=false" in lines


def test_bad_planner_params_stop_the_sweep_before_any_row(tmp_path: Path, capsys) -> None:
    assert cli.main(["experiments", "--layouts", "4", "--densities", "MedD", "--seeds", "0",
                     "--out", str(tmp_path), "--planner-param", "torch_threads:=two"]) == 2
    assert "torch_threads takes an integer" in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "no row may start"


def test_table_only_uses_existing_rows_and_names_the_missing(tmp_path: Path, capsys) -> None:
    row = tmp_path / "L4-MedD-s0-dsip-60s"
    row.mkdir()
    (row / "metrics.json").write_text(json.dumps(_metrics(12.5)))
    assert cli.main(["experiments", "--layouts", "4", "--densities", "MedD", "--seeds", "0",
                     "--duration", "60", "--out", str(tmp_path), "--table-only"]) == 0
    out = capsys.readouterr().out
    assert "| 4 | MedD | 1 | lanes-per-direction | dsip | 0 | 12.50 |" in out
    assert "| abrupt decel. | stops/veh | never stopped | planner p50/p99 ms |" in out
    assert "| 0 | 0 | 1.25 | 0.40 | 10/30 | 3 |" in out
    assert "Not run: L4-MedD-s0-fixed-time-60s" in out
    assert not (tmp_path / "L4-MedD-s0-fixed-time-60s").exists(), "--table-only must not start a run"
    assert "Not run" in (tmp_path / "table.md").read_text()


def test_table_names_the_commit_of_each_row(tmp_path: Path) -> None:
    """results.json carries each row's ``source_revision`` from its run_config.json (None for a
    row without one, or with one that cannot be read), and table.md counts the rows per commit."""
    for name, config in (("L4-MedD-s0-dsip-60s", {"source_revision": "abc1234"}),
                         ("L4-MedD-s0-fixed-time-60s", None)):
        row = tmp_path / name
        row.mkdir()
        (row / "metrics.json").write_text(json.dumps(_metrics(12.5)))
        if config is not None:
            (row / "run_config.json").write_text(json.dumps(config))
    args = ["experiments", "--layouts", "4", "--densities", "MedD", "--seeds", "0", "--duration", "60",
            "--out", str(tmp_path), "--table-only"]
    assert cli.main(args) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert [r["source_revision"] for r in results] == ["abc1234", None]
    assert "Rows from: abc1234 (1), not recorded (1)" in (tmp_path / "table.md").read_text()
    (tmp_path / "L4-MedD-s0-fixed-time-60s" / "run_config.json").write_text("{not json")
    assert cli.main(args) == 0
    assert json.loads((tmp_path / "results.json").read_text())[1]["source_revision"] is None


def test_demand_scales_multiply_the_rows_and_name_their_directories(tmp_path: Path, capsys) -> None:
    """Each --demand-scales value is a set of rows of its own; its directory, its results.json row
    and its table row name the scale and the reading (Table I's rows keep their names)."""
    base = ["experiments", "--layouts", "4", "--densities", "MedD", "--seeds", "0", "--duration", "60",
            "--controllers", "dsip"]
    assert cli.main([*base, "--demand-scales", "0.5", "1", "--ablations", "--dry-run"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[:2] == ["layout 4 MedD x0.5 seed 0 dsip ", "layout 4 MedD seed 0 dsip "]
    assert "layout 8 MaxD x0.5 seed 0 dsip-no-cbs use_cbs:=false" in lines and len(lines) == 2 + 2 * 2
    for name in ("L4-MedD-s0-dsip-60s-x0.5-per-movement", "L4-MedD-s0-dsip-60s-per-movement"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps(_metrics(12.5)))
    assert cli.main([*base, "--demand-scales", "0.5", "1", "0.25", "--demand-reading", "lanes-per-movement",
                     "--out", str(tmp_path), "--table-only"]) == 0
    out = capsys.readouterr().out
    assert "| 4 | MedD | 0.5 | lanes-per-movement | dsip | 0 | 12.50 |" in out
    assert "| 4 | MedD | 1 | lanes-per-movement | dsip | 0 | 12.50 |" in out
    assert "Not run: L4-MedD-s0-dsip-60s-x0.25-per-movement" in out
    results = json.loads((tmp_path / "results.json").read_text())
    assert [(r["demand_scale"], r["demand_reading"]) for r in results] == [
        (0.5, "lanes-per-movement"), (1.0, "lanes-per-movement")]
