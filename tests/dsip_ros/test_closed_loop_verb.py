"""`dsip closed-loop`: its planner settings and the count of vehicles past the junction (no run started)."""

from __future__ import annotations

import pytest

from dsip_ros import cli
from dsip_ros import types as t
from dsip_ros.commands.closed_loop import METRIC_KEYS, past_junction, planner_config


def test_params_become_typed_planner_settings() -> None:
    cfg = planner_config(["use_cbs=false", "follow_fallback=0", "cbs_budget_s=0.1", "seed=3"])
    assert cfg.use_cbs is False and cfg.follow_fallback is False
    assert cfg.cbs_budget_s == pytest.approx(0.1) and cfg.seed == 3


@pytest.mark.parametrize(("param", "message"), [
    ("nope=1", "one of the planner settings"),
    ("use_cbs", "NAME=VALUE"),
    ("use_cbs=maybe", "not a boolean"),
    ("cbs_budget_s=fast", "not a float"),
    ("promotions_per_vehicle=-3", "invalid planner settings"),
    ("fallback_max_decel_mps2=9.5", "fallback_emergency_decel_mps2"),
])
def test_bad_params_are_clear_errors_that_name_them(param: str, message: str, capsys) -> None:
    assert cli.main(["closed-loop", "--param", param]) != 0
    assert message in capsys.readouterr().err


def _vehicle(vid: str, lane: str, route_index: int) -> t.VehicleState:
    return t.VehicleState(id=vid, x_m=0.0, y_m=0.0, heading_rad=0.0, speed_mps=5.0, accel_mps2=0.0,
                          lane_id=lane, route_edges=("in", "out"), route_index=route_index)


def _snap(step: int, *vehicles: t.VehicleState) -> t.StateSnapshot:
    return t.StateSnapshot(step=step, time_s=step * 0.1, step_length_s=0.1, vehicles=vehicles)


def test_past_junction_counts_each_vehicle_once_from_its_second_normal_lane_on() -> None:
    snaps = [
        _snap(50, _vehicle("a", "w_in_0", 0)),
        _snap(100, _vehicle("a", ":c_0_0", 0), _vehicle("b", "s_in_0", 0)),      # inside: not yet
        _snap(150, _vehicle("a", "e_out_0", 1)),
        _snap(200, _vehicle("b", "n_out_0", 1)),                                  # a has left the map
    ]
    assert past_junction(snaps) == [(10, 0), (20, 2)]


def test_out_that_holds_files_is_refused_before_any_run(tmp_path, capsys) -> None:
    (tmp_path / "closed_loop.json").write_text("{}\n")
    assert cli.main(["closed-loop", "--out", str(tmp_path)]) != 0
    assert "never overwritten" in capsys.readouterr().err
    assert (tmp_path / "closed_loop.json").read_text() == "{}\n"


def test_printed_metrics_are_run_metrics_fields_with_the_stops() -> None:
    import dataclasses

    from sim_bridge.metrics import RunMetrics

    assert set(METRIC_KEYS) <= {f.name for f in dataclasses.fields(RunMetrics)}
    assert {"stops_per_vehicle", "never_stopped_share", "stopped_vehicles"} <= set(METRIC_KEYS)
