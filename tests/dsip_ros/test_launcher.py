"""Process supervision: child death is reported with its name and output; no orphans survive stop."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dsip_ros.launcher import ChildFailedError, ChildSpec, LaunchError, Supervisor, group_alive
from dsip_ros.progress import Progress, parse_progress, render_bar, summary_table

PY = sys.executable


def spec(name: str, code: str, marker: str | None = None) -> ChildSpec:
    return ChildSpec(name, (PY, "-u", "-c", code), ready_marker=marker)


def test_child_spec_validation() -> None:
    with pytest.raises(ValueError):
        ChildSpec("", ("x",))
    with pytest.raises(ValueError):
        ChildSpec("a", ())


def test_dead_child_is_named_with_its_last_lines(tmp_path: Path) -> None:
    sup = Supervisor(dict(os.environ), log_dir=tmp_path / "logs")
    main = sup.start(spec("main", "import time; time.sleep(30)"))
    sup.start(spec("worker", "print('step 1'); print('boom: bad thing'); raise SystemExit(4)"))
    try:
        with pytest.raises(ChildFailedError) as info:
            sup.run_until_exit(main, poll_s=0.05)
        err = info.value
        assert err.name == "worker" and err.returncode == 4
        assert "boom: bad thing" in str(err) and "exit code 4" in str(err)
    finally:
        sup.stop_all()
    assert main.poll() is not None
    assert "boom: bad thing" in (tmp_path / "logs" / "worker.log").read_text()


def test_stop_kills_the_whole_process_group_including_grandchildren(tmp_path: Path) -> None:
    # the child starts a grandchild that ignores SIGINT and SIGTERM; stop() must still end both
    code = (
        "import subprocess, sys, time, signal\n"
        "g = subprocess.Popen([sys.executable, '-c', 'import signal, time; "
        "signal.signal(signal.SIGINT, signal.SIG_IGN); signal.signal(signal.SIGTERM, signal.SIG_IGN); "
        "print(\"G\", flush=True); time.sleep(60)'])\n"
        "print('READY', g.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    sup = Supervisor(dict(os.environ))
    child = sup.start(spec("parent", code, marker="READY"))
    sup.wait_ready([child], timeout_s=20)
    grandchild = int(next(line for line in child.lines if line.startswith("READY")).split()[1])
    pgid = child.pid
    t0 = time.monotonic()
    sup.stop(child, grace_s=1.0)
    assert time.monotonic() - t0 < 15
    assert child.poll() is not None
    deadline = time.monotonic() + 5
    while group_alive(pgid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not group_alive(pgid), "a process of the child's group survived"
    stat = Path(f"/proc/{grandchild}/stat")
    assert not stat.exists() or stat.read_text().split(")")[-1].split()[0] == "Z", "grandchild alive"


def test_ready_timeout_and_start_failure(tmp_path: Path) -> None:
    sup = Supervisor(dict(os.environ))
    silent = sup.start(spec("silent", "import time; time.sleep(30)", marker="READY"))
    try:
        with pytest.raises(ChildFailedError, match="did not report 'READY'"):
            sup.wait_ready([silent], timeout_s=0.5)
    finally:
        sup.stop_all(grace_s=1.0)
    with pytest.raises(LaunchError, match="could not start"):
        sup.start(ChildSpec("nope", ("/nonexistent/binary",)))


def test_killed_child_reports_the_signal() -> None:
    sup = Supervisor(dict(os.environ))
    main = sup.start(spec("main", "import time; time.sleep(30)"))
    victim = sup.start(spec("victim", "import os, signal; os.kill(os.getpid(), signal.SIGKILL)"))
    try:
        with pytest.raises(ChildFailedError, match="killed by SIGKILL") as info:
            sup.run_until_exit(main, poll_s=0.05)
        assert info.value.name == "victim"
    finally:
        sup.stop_all(grace_s=1.0)
    assert victim.poll() is not None


def test_progress_lines_and_summary() -> None:
    p = parse_progress('PROGRESS {"t": 30.0, "duration": 60.0, "active": 12, "wall": 3.0, "rtf": 10.0}')
    assert p == Progress(30.0, 60.0, 12, 3.0, 10.0) and p.fraction == 0.5
    assert parse_progress("PROGRESS {broken") is None and parse_progress("hello") is None
    bar = render_bar(p, width=10)
    assert bar.startswith("[#####-----]") and "RTF  10.0" in bar
    table = summary_table({"controller": "fixed-time", "mean_time_loss_s": 12.345, "gap_violations": 0,
                           "stops_per_vehicle": 0.834, "never_stopped_share": 0.3125,
                           "lockstep": {"host_misses_total": 2, "plan_misses": 1}})
    assert "12.35 s" in table and "fixed-time" in table
    assert "0.83" in table and "31.2%" in table
    assert any("lockstep misses" in line and line.rstrip("| ").endswith("3") for line in table.splitlines())
    assert "late plan switches" not in table
    # in realtime nothing waits for a plan: the table shows the executors' late switches instead
    realtime = summary_table({"controller": "dsip", "sync": "realtime",
                              "lockstep": {"host_misses_total": 0, "plan_misses": 114},
                              "executors": {"late_switches": 7}})
    assert "lockstep misses" not in realtime
    late = [line for line in realtime.splitlines() if "late plan switches" in line]
    assert len(late) == 1 and late[0].rstrip("| ").endswith("7")


def test_executor_totals_add_up_the_hosts_and_name_an_unreadable_one(tmp_path: Path) -> None:
    import json

    from dsip_ros.commands.run import executor_totals

    assert executor_totals([]) is None
    for i, (late, fallbacks) in enumerate([(2, {"no_trajectory": 5}), (3, {"no_trajectory": 1, "stale": 4})]):
        (tmp_path / f"executor_host_{i}.json").write_text(json.dumps(
            {"late_switches": late, "trajectory_commands": 10, "fallbacks": fallbacks}))
    (tmp_path / "executor_host_2.json").write_text("{not json")
    got = executor_totals(sorted(tmp_path.glob("executor_host_*.json")))
    assert got["hosts"] == 3 and got["unreadable"] == ["executor_host_2.json"]
    assert got["late_switches"] == 5 and got["trajectory_commands"] == 20 and got["steps_skipped"] == 0
    assert got["fallbacks"] == {"no_trajectory": 6, "stale": 4}


def test_run_refuses_missing_components_with_a_clear_message(monkeypatch, tmp_path: Path) -> None:
    from dsip_ros.cli import CliError
    from dsip_ros.commands import run as run_cmd
    from dsip_ros.config import RunConfig, ScenarioChoice

    monkeypatch.setattr(run_cmd, "available", lambda module: False)
    dsip = RunConfig(scenario=ScenarioChoice(controller="dsip"), out_dir=tmp_path)
    with pytest.raises(CliError, match="--controller dsip needs the roadside planner"):
        run_cmd.check_components(dsip)
    rec = RunConfig(scenario=ScenarioChoice(), out_dir=tmp_path, record=True)
    with pytest.raises(CliError, match="--record needs the recorder"):
        run_cmd.check_components(rec)
    run_cmd.check_components(RunConfig(scenario=ScenarioChoice(), out_dir=tmp_path))  # nothing missing
    assert run_cmd.best_controller() == "fixed-time"
    # planner code present but no trained prior: refused before anything starts
    monkeypatch.setattr(run_cmd, "available", lambda module: True)
    monkeypatch.setattr(run_cmd, "planner_ready", lambda: False)
    with pytest.raises(CliError, match=r"prior\.pt"):
        run_cmd.check_components(dsip)
    assert run_cmd.best_controller() == "fixed-time"


def test_run_arguments_become_a_validated_config(tmp_path: Path) -> None:
    import argparse

    from dsip_ros.cli import CliError
    from dsip_ros.commands import run as run_cmd

    p = argparse.ArgumentParser()
    run_cmd.add_run_arguments(p)
    cfg = run_cmd.config_from_args(p.parse_args(
        ["--layout", "8", "--density", "MaxD", "--controller", "fixed-time", "--duration", "30",
         "--out", str(tmp_path), "--executor-hosts", "2", "--sync", "realtime"]))
    s = cfg.scenario
    assert (s.layout, s.density, cfg.executor_hosts, cfg.sync) == (8, "MaxD", 2, "realtime")
    assert cfg.out_dir == tmp_path.resolve() and cfg.lockstep_timeout_s == run_cmd.LOCKSTEP_TIMEOUT_S
    dsip = run_cmd.config_from_args(p.parse_args(["--controller", "dsip"]))
    assert dsip.lockstep_timeout_s == run_cmd.PLANNER_LOCKSTEP_TIMEOUT_S
    assert run_cmd.config_from_args(p.parse_args(["--controller", "dsip", "--lockstep-timeout", "3"])
                                    ).lockstep_timeout_s == 3.0
    with pytest.raises(CliError, match="duration_s"):
        run_cmd.config_from_args(p.parse_args(["--duration", "-5", "--controller", "fixed-time"]))
    with pytest.raises(CliError, match="executor_hosts"):
        run_cmd.config_from_args(p.parse_args(["--executor-hosts", "0", "--controller", "fixed-time"]))


def test_run_config_records_the_demand_and_the_bridge_gets_it(tmp_path: Path) -> None:
    import argparse
    import json

    from dsip_ros.cli import CliError
    from dsip_ros.commands import run as run_cmd

    p = argparse.ArgumentParser()
    run_cmd.add_run_arguments(p)
    base = ["--controller", "fixed-time", "--out", str(tmp_path)]
    plain = run_cmd.config_from_args(p.parse_args(base))
    recorded = run_cmd.write_run_config(plain)
    assert (recorded["demand_scale"], recorded["demand_reading"]) == (1.0, "lanes-per-direction")
    cfg = run_cmd.config_from_args(p.parse_args(
        [*base, "--demand-scale", "0.25", "--demand-reading", "lanes-per-movement", "--record"]))
    assert (cfg.scenario.demand_scale, cfg.scenario.demand_reading) == (0.25, "lanes-per-movement")
    run_cmd.write_run_config(cfg)
    on_disk = json.loads((tmp_path / "run_config.json").read_text())
    assert (on_disk["demand_scale"], on_disk["demand_reading"]) == (0.25, "lanes-per-movement")
    assert on_disk["density"] == "MedD" and "source_revision" in on_disk
    bridge, _, _, recorder, _ = run_cmd._child_specs(cfg, "python")
    rules = [bridge.argv[i + 1] for i, a in enumerate(bridge.argv) if a == "-p"]
    assert "demand_scale:=0.25" in rules and "demand_reading:=lanes-per-movement" in rules
    assert "demand_scale=0.25" in recorder.argv and "demand_reading=lanes-per-movement" in recorder.argv
    default_out = run_cmd.config_from_args(
        p.parse_args(["--controller", "fixed-time", "--demand-scale", "0.5"]))
    assert default_out.out_dir.name.startswith("layout4-MedD-fixed-time-seed0-x0.5-")
    for value in ("0.04", "2.1", "nan", "inf"):
        with pytest.raises(CliError, match=rf"--demand-scale must be .*within 0\.05\.\.2.*got {value}"):
            run_cmd.config_from_args(p.parse_args([*base, "--demand-scale", value]))


def test_planner_params_reach_the_planner_command_line_and_bad_ones_stop_the_run_first(tmp_path) -> None:
    import argparse

    from dsip_ros.cli import CliError
    from dsip_ros.commands import run as run_cmd

    p = argparse.ArgumentParser()
    run_cmd.add_run_arguments(p)
    base = ["--controller", "dsip", "--out", str(tmp_path)]
    cfg = run_cmd.config_from_args(p.parse_args(
        [*base, "--planner-param", "torch_threads:=3", "--planner-param", "use_cbs:=false",
         "--planner-param", "torch_threads:=2", "--planner-param", "profile_checkpoint:=/m/p 1.pt"]))
    assert cfg.planner_params == (("use_cbs", False), ("torch_threads", 2),
                                  ("profile_checkpoint", "/m/p 1.pt"))
    _, _, planner, _, _ = run_cmd._child_specs(cfg, "python")
    argv = list(planner.argv)
    assert argv[:3] == ["python", "-m", run_cmd.PLANNER_MODULE]
    rules = [argv[i + 1] for i, a in enumerate(argv) if a == "-p"]
    # plans are signed by default: the planner gets the run's signing key, the hosts its public key
    key = tmp_path.resolve() / "keys" / "plan_signing_key.pem"
    assert rules == ["use_sim_time:=true", f"out_dir:={tmp_path.resolve()}", f"signing_key_file:={key}",
                     "use_cbs:=false", "torch_threads:=2", "profile_checkpoint:='/m/p 1.pt'"]
    _, hosts, _, _, _ = run_cmd._child_specs(cfg, "python")
    verify = list(hosts[0].argv)
    assert verify[verify.index("--verify-key") + 1] == str(key.with_name("plan_verify_key.pem"))
    unsigned = run_cmd.config_from_args(p.parse_args([*base, "--no-signing"]))
    _, hosts, planner, _, _ = run_cmd._child_specs(unsigned, "python")
    assert "--allow-unsigned" in hosts[0].argv and not any("signing_key_file" in a for a in planner.argv)
    for rule, match in [("use_cb:=false", r"use_cb \(did you mean use_cbs"),
                        ("torch_threads:=2.5", "torch_threads takes an integer"),
                        ("torch_threads:=0", "torch_threads must be >= 1"),
                        ("out_dir:=/tmp/x", "set by dsip run itself"),
                        ("use_cbs", "NAME:=VALUE")]:
        with pytest.raises(CliError, match=match):
            run_cmd.config_from_args(p.parse_args([*base, "--planner-param", rule]))
    with pytest.raises(CliError, match="planner-driven controller"):
        run_cmd.config_from_args(p.parse_args(["--controller", "fixed-time", "--planner-param", "seed:=1"]))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux only")
def test_children_of_a_sigkilled_launcher_get_sigterm(tmp_path: Path) -> None:
    # a launcher (Supervisor in its own process) starts a child, then is SIGKILLed: no stop()
    # runs, yet the child must end (an orphaned executor host would join a later run)
    launcher = (
        "import os, sys, time\n"
        "from dsip_ros.launcher import ChildSpec, Supervisor\n"
        "sup = Supervisor(dict(os.environ))\n"
        "c = sup.start(ChildSpec('sleeper', (sys.executable, '-c', "
        "'import time; print(\"UP\", flush=True); time.sleep(120)'), ready_marker='UP'))\n"
        "sup.wait_ready([c], timeout_s=20)\n"
        "print('CHILD', c.pid, flush=True)\n"
        "time.sleep(120)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", launcher], stdout=subprocess.PIPE, text=True,
                            cwd=str(Path(__file__).resolve().parents[2]))
    try:
        line = proc.stdout.readline()
        assert line.startswith("CHILD"), line
        child = int(line.split()[1])
        assert _alive(child)
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 10
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child), "the child outlived its SIGKILLed launcher"
    finally:
        proc.kill()
        proc.wait(timeout=10)


def _alive(pid: int) -> bool:
    stat = Path(f"/proc/{pid}/stat")
    try:
        return stat.read_text().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
