"""`dsip movements`: the per-movement table of two runs side by side, and its errors."""

from __future__ import annotations

import json

from dsip_ros import cli
from tests.sim_bridge.test_tripinfo import TRIPS


def _run(tmp_path, name, text):
    run = tmp_path / name
    (run / "sumo").mkdir(parents=True)
    (run / "sumo" / "tripinfo.xml").write_text(text)
    return run


def test_two_runs_side_by_side_with_a_total_row(tmp_path, capsys):
    a = _run(tmp_path, "dsip-row", TRIPS)
    b = _run(tmp_path, "signal-row", TRIPS.replace('arrivalLane="N_out_0"', 'arrivalLane="S_out_0"', 1))
    assert cli.main(["movements", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    lines = {line.split(" | ")[0].lstrip("| "): line for line in out.splitlines() if line.startswith("| ")}
    assert "dsip-row arrived" in lines["movement"] and "signal-row arrived" in lines["movement"]
    assert lines["E_in->N_out"] == "| E_in->N_out | 2 | 9.0 | 1.0 | 1 | 14.0 | 2.0 |"
    assert lines["E_in->S_out"] == "| E_in->S_out | 0 | - | - | 1 | 4.0 | 0.0 |"
    assert lines["all"] == "| all | 3 | 14.3 | 1.0 | 3 | 14.3 | 1.0 |"
    assert "dsip-row: not arrived by the end, per depart edge: E_in 1" in out
    assert "dsip-row: SUMO waitingCount per vehicle, over the 4 in the file: 1.50" in out


def test_json_lists_every_movement_of_every_run(tmp_path, capsys):
    a = _run(tmp_path, "one", TRIPS)
    assert cli.main(["movements", "--json", str(a)]) == 0
    doc = json.loads(capsys.readouterr().out)
    (run,) = doc["runs"]
    assert [m["movement"] for m in run["movements"]] == ["E_in->N_out", "E_in->W_out"]
    assert run["unfinished_by_depart_edge"] == {"E_in": 1}
    assert run["vehicles"] == 4 and run["sumo_waiting_count_mean"] == 1.5
    assert run["movements"][0]["mean_waiting_count"] == 0.5


def test_a_file_without_waiting_counts_says_so_and_gives_null(tmp_path, capsys):
    a = _run(tmp_path, "old", TRIPS.replace('waitingCount="', 'x="'))
    assert cli.main(["movements", str(a)]) == 0
    assert "old: SUMO waitingCount per vehicle, over the 4 in the file: - (not in the file)" in \
        capsys.readouterr().out
    assert cli.main(["movements", "--json", str(a)]) == 0
    (run,) = json.loads(capsys.readouterr().out)["runs"]
    assert run["sumo_waiting_count_mean"] is None and run["movements"][0]["mean_waiting_count"] is None


def test_a_run_without_a_tripinfo_file_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "empty-run").mkdir()
    assert cli.main(["movements", str(tmp_path / "empty-run")]) != 0
    assert "sumo/tripinfo.xml" in capsys.readouterr().err


def test_two_runs_of_the_same_name_are_told_apart_by_their_paths(tmp_path, capsys):
    a = _run(tmp_path / "s11", "L8-MedD-dsip", TRIPS)
    b = _run(tmp_path / "s12", "L8-MedD-dsip", TRIPS)
    assert cli.main(["movements", str(a), str(b)]) == 0
    head = capsys.readouterr().out.splitlines()[0]
    assert f"{a} arrived" in head and f"{b} arrived" in head
