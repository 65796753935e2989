"""What `dsip run` does with faults and keys before and around the nodes: restarting a killed child,
the kill schedule, the recorded settings, the hosts' counters added up, keys checked up front."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import pytest

from dsip_ros.cli import CliError
from dsip_ros.commands import run as run_cmd
from dsip_ros.config import HostConfig, RunConfig, ScenarioChoice
from dsip_ros.faults import KillFault, parse_faults
from dsip_ros.launcher import ChildSpec, Supervisor
from dsip_ros.signing import generate_key_pair


def _args(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    run_cmd.add_run_arguments(p)
    return p.parse_args(list(argv))


def test_a_restarted_child_runs_again_and_its_log_goes_on(tmp_path: Path) -> None:
    sup = Supervisor(env={"PATH": "/usr/bin:/bin"}, log_dir=tmp_path)
    code = "import os, time; print('up', os.getpid(), flush=True); time.sleep(60)"
    child = sup.start(ChildSpec("worker", (sys.executable, "-c", code), ready_marker="up"))
    sup.wait_ready([child], 20)
    fresh = sup.restart(child)
    sup.wait_ready([fresh], 20)
    try:
        assert child.poll() == -9 and fresh.poll() is None and fresh.pid != child.pid
        assert sup.children == [fresh]
        sup.check_alive()                       # the replaced child does not count as a death
    finally:
        sup.stop_all(grace_s=1.0)
    log = (tmp_path / "worker.log").read_text()
    assert log.count("up ") == 2 and "killed (killed by SIGKILL) and restarted by the launcher" in log


def test_kill_faults_are_carried_out_at_their_simulation_time(tmp_path: Path) -> None:
    sup = Supervisor(env={"PATH": "/usr/bin:/bin"}, log_dir=tmp_path)
    sleeper = (sys.executable, "-c", "import time; print('up', flush=True); time.sleep(60)")
    bridge = sup.start(ChildSpec("bridge", (sys.executable, "-c", "import time; time.sleep(1.5)")))
    planner = sup.start(ChildSpec("planner", sleeper, ready_marker="up"))
    sim_time_s = [0.0]
    kills: list[dict] = []
    import threading

    def clock() -> None:          # the bridge's progress reports, as on_line records them
        for t in (5.0, 10.0, 15.0):
            time.sleep(0.3)
            sim_time_s[0] = t
    threading.Thread(target=clock, daemon=True).start()
    try:
        assert run_cmd._watch(sup, bridge, (KillFault("planner", 9.0),), sim_time_s, kills) == 0
        restarted = next(c for c in sup.children if c.name == "planner")
        assert restarted is not planner and planner.poll() == -9 and restarted.poll() is None
    finally:
        sup.stop_all(grace_s=1.0)
    assert len(kills) == 1 and kills[0]["spec"] == "kill-planner@9" and kills[0]["killed_at_sim_s"] >= 9.0


def test_faults_and_signing_are_recorded_and_reach_the_children(tmp_path: Path) -> None:
    cfg = run_cmd.config_from_args(_args("--controller", "dsip", "--out", str(tmp_path), "--seed", "3",
                                         "--fault", "plan@executor:delay=100~50",
                                         "--fault", "kill-executor@60"))
    assert [f.spec() for f in cfg.faults] == ["plan@executor:delay=100~50,seed=3000", "kill-executor@60"]
    assert cfg.bridge_config().progress_interval_s == 1.0      # kill faults are timed per second
    data = cfg.to_json_dict()
    assert data["faults"] == ["plan@executor:delay=100~50,seed=3000", "kill-executor@60"]
    assert data["sign_plans"] is True and data["keys_dir"] == str(tmp_path.resolve() / "keys")
    _, hosts, _, recorder, _ = run_cmd._child_specs(
        RunConfig(scenario=cfg.scenario, out_dir=cfg.out_dir, faults=cfg.faults, record=True), "python")
    argv = list(hosts[0].argv)
    assert argv[argv.index("--fault") + 1] == "plan@executor:delay=100~50,seed=3000"
    assert "faults=plan@executor:delay=100~50,seed=3000;kill-executor@60" in recorder.argv
    assert "plan_signing=on" in recorder.argv


def test_bad_faults_and_keys_stop_the_run_before_it_starts(tmp_path: Path) -> None:
    with pytest.raises(CliError, match=r"(?s)bad --fault 'plan@executor:drop=2'.*SPEC is one of"):
        run_cmd.config_from_args(_args("--controller", "dsip", "--fault", "plan@executor:drop=2"))
    with pytest.raises(CliError, match="needs a planner-driven controller"):
        run_cmd.config_from_args(_args("--controller", "fixed-time", "--fault", "kill-planner@10"))
    with pytest.raises(CliError, match="names executor host 1"):
        run_cmd.config_from_args(_args("--controller", "dsip", "--fault", "kill-executor@10#1"))
    with pytest.raises(CliError, match="exclude each other"):
        run_cmd.config_from_args(_args("--controller", "dsip", "--keys", str(tmp_path), "--no-signing"))
    empty = tmp_path / "empty"
    empty.mkdir()
    cfg = run_cmd.config_from_args(_args("--controller", "dsip", "--keys", str(empty),
                                         "--out", str(tmp_path)))
    with pytest.raises(CliError, match="plan signing: cannot read the signing key"):
        run_cmd.prepare_keys(cfg)
    generate_key_pair(empty)
    run_cmd.prepare_keys(cfg)                       # a made pair is accepted as it is
    own = run_cmd.config_from_args(_args("--controller", "dsip", "--out", str(tmp_path / "run")))
    run_cmd.prepare_keys(own)
    first = (own.keys_path / "plan_verify_key.pem").read_bytes()
    run_cmd.prepare_keys(own)                       # a run in the same folder keeps its pair
    assert (own.keys_path / "plan_verify_key.pem").read_bytes() == first


def test_a_planner_driven_host_needs_a_key_or_an_explicit_opt_out() -> None:
    with pytest.raises(ValueError, match="needs the planner's verify key"):
        HostConfig(controller="dsip")
    with pytest.raises(ValueError, match="exclude each other"):
        HostConfig(controller="dsip", verify_key_file="k.pem", allow_unsigned=True)
    assert HostConfig(controller="dsip", allow_unsigned=True).allow_unsigned
    assert HostConfig().verify_key_file == ""       # SUMO-driven hosts execute no plans


def test_executor_totals_add_up_rejections_degradation_and_link_counters(tmp_path: Path) -> None:
    for i, (forged, follow, mrm) in enumerate(((2, 10, 1), (1, 5, 0))):
        (tmp_path / f"executor_host_{i}.json").write_text(json.dumps({
            "commands": 10, "plans_verified": 7, "plan_rejections": {"forged": forged},
            "degradation": {"degraded_steps": 3, "vehicles_degraded": 2, "vehicles_mrm": mrm,
                            "commands": {"degraded_follow": follow}, "vehicles": {"degraded_follow": 2}},
            "plan_link_fault": {"spec": "plan@executor:drop=0.1,seed=0", "dropped": i}}))
    out = run_cmd.executor_totals(sorted(tmp_path.glob("executor_host_*.json")))
    assert out["plans_verified"] == 14 and out["plan_rejections"] == {"forged": 3}
    assert out["degradation"] == {"degraded_steps": 6, "vehicles_degraded": 4, "vehicles_mrm": 1,
                                  "commands": {"degraded_follow": 15}, "vehicles": {"degraded_follow": 4}}
    assert [link["dropped"] for link in out["plan_link_faults"]] == [0, 1]


def test_planner_first_plan_lines_are_read_into_numbers() -> None:
    line = "PLANNER FIRST PLAN step=108 plan_id=28 after_first_states_ms=310.2 signed=True"
    assert run_cmd._first_plan_fields(line) == {"step": 108, "plan_id": 28, "after_first_states_ms": 310.2,
                                                "signed": True}


def test_parsed_faults_are_what_a_run_config_takes() -> None:
    with pytest.raises(ValueError, match="parsed LinkFault/KillFault"):
        RunConfig(scenario=ScenarioChoice(controller="dsip"), out_dir=Path("o"), faults=("drop=0.1",))
    cfg = RunConfig(scenario=ScenarioChoice(controller="dsip"), out_dir=Path("o"),
                    faults=parse_faults(["plan@executor:drop=0.1"], 0))
    assert cfg.host_config(0).faults == ("plan@executor:drop=0.1,seed=0",) and not cfg.kill_faults
