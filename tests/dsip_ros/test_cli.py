from __future__ import annotations

import pytest

from dsip_ros import cli


def test_cli_lists_doctor_and_version(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["--version"])
    assert exc.value.code == 0
    assert "dsip-ros" in capsys.readouterr().out
    assert cli.main(["doctor"]) == 0
    assert "ok      dsip_msgs" in capsys.readouterr().out


def test_unknown_verb_is_an_error(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        cli.main(["no-such-verb"])
    assert exc.value.code == 2


def test_user_errors_are_caught_when_run_as_module(tmp_path) -> None:
    """`python -m dsip_ros.cli` reports a CliError as `dsip: ...` with exit 2, not a traceback."""
    import subprocess
    import sys

    missing = tmp_path / "no-such-bag"
    for argv in (["-m", "dsip_ros.cli"], ["-m", "dsip_ros"]):
        result = subprocess.run(
            [sys.executable, *argv, "bag", "info", str(missing)], capture_output=True, text=True, check=False,
        )
        assert result.returncode == 2, result.stderr
        assert result.stderr.startswith("dsip: ") and "Traceback" not in result.stderr


def test_building_the_parser_imports_no_heavy_dependency() -> None:
    """`dsip --help` stays fast: verbs import torch, rclpy and libsumo only when they run."""
    import subprocess
    import sys

    code = (
        "import sys, dsip_ros.cli as c; c.build_parser(); "
        "print(','.join(m for m in ('torch', 'rclpy', 'libsumo') if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == ""


def test_a_reader_that_stops_early_is_not_a_traceback(tmp_path) -> None:
    """`dsip movements A B | head`: stdout closed before the table is written gives exit 141
    (as a shell reports for a C tool) and nothing on stderr, not a BrokenPipeError traceback."""
    import subprocess
    import sys

    from tests.sim_bridge.test_tripinfo import TRIPS

    (tmp_path / "run" / "sumo").mkdir(parents=True)
    (tmp_path / "run" / "sumo" / "tripinfo.xml").write_text(TRIPS)
    proc = subprocess.Popen([sys.executable, "-m", "dsip_ros.cli", "movements", str(tmp_path / "run")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.stdout.close()                      # before the interpreter has even started
    err = proc.stderr.read()
    assert proc.wait(timeout=60) == cli.EXIT_BROKEN_PIPE, err
    assert err == ""


@pytest.mark.parametrize("value", ["0.04", "2.1", "nan"])
@pytest.mark.parametrize("argv", [
    ["run", "--controller", "fixed-time", "--demand-scale"],
    ["closed-loop", "--demand-scale"],
    ["experiments", "--layouts", "4", "--densities", "MedD", "--seeds", "0", "--demand-scales", "0.5"],
    ["bench", "planner", "--layouts", "4", "--densities", "MedD", "--demand-scales"],
    ["bench", "run", "--demand-scale"],
    ["bench", "record", "--demand-scale"],
])
def test_every_verb_that_builds_a_scenario_refuses_a_demand_scale_outside_its_range(
        argv, value, tmp_path, capsys) -> None:
    out = ["--keep" if argv[0] == "bench" and argv[1] != "planner" else "--out", str(tmp_path / "out")]
    if argv[:2] == ["bench", "planner"]:
        out = []
    assert cli.main([*argv, value, *out]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dsip: --demand-scale") and "within 0.05..2" in err and f"got {value}" in err
    assert not (tmp_path / "out").exists(), "nothing may start"


def test_demand_flags_are_documented(capsys) -> None:
    for argv in (["run"], ["experiments"], ["closed-loop"], ["bench", "planner"], ["bench", "run"]):
        with pytest.raises(SystemExit):
            cli.main([*argv, "--help"])
        text = " ".join(capsys.readouterr().out.split())
        assert "multiplier" in text and "Table I's density, 0.05..2" in text, argv
        assert "--demand-reading {lanes-per-direction,lanes-per-movement}" in text, argv
