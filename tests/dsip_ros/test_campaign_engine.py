"""The campaign engine with a fake runner on threads (no SUMO, no Ray): finished rows are skipped,
a row whose settings changed runs again, a failing row is retried once and then reported with
its log's tail while the others finish, and ``dsip experiments`` writes the tidy results."""

from __future__ import annotations

import json
import threading
from pathlib import Path

import pandas as pd
import pytest

from dsip_ros import cli
from dsip_ros.campaign import engine
from dsip_ros.campaign.engine import Engine, RowOutcome, RowTask, ThreadBackend, row_status
from dsip_ros.campaign.spec import parse_campaign


class FakeRunner:
    """Writes what a finished dsip run leaves (metrics.json, run_config.json, timeseries.csv,
    run.log); rows named in ``fail`` fail that many times first."""

    def __init__(self, fail: dict[str, int] | None = None) -> None:
        self.fail = dict(fail or {})
        self.calls: list[str] = []
        self.lock = threading.Lock()

    def __call__(self, task: RowTask) -> RowOutcome:
        with self.lock:
            self.calls.append(task.name)
            failing = self.fail.get(task.name, 0) > 0
            if failing:
                self.fail[task.name] -= 1
        task.path.mkdir(parents=True, exist_ok=True)
        (task.path / "run.log").write_text("starting\n" + ("bridge died: boom\n" if failing else "ok\n"))
        if failing:
            return RowOutcome(task.name, False, 0.1, 2, "dsip run exited with 2",
                              engine.log_tail(task.path / "run.log"))
        config = {**task.expected_config(), "source_revision": "abc1234",
                  "provenance": {"commit": "abc1234", "dirty": False, "source_revision": "abc1234",
                                 "python": "3.11.7", "packages": {"numpy": "2.4"},
                                 "machine": {"hostname": "box", "cpus": 2}}}
        (task.path / "run_config.json").write_text(json.dumps(config))
        metrics = {"completed": True, "mean_time_loss_s": 10.0 + task.seed, "throughput_veh_per_h": 1000.0,
                   "vehicles_departed": 98, "vehicles_waiting_to_enter": 2, "controller": task.controller,
                   "seed": task.seed,
                   "planner": {"fallbacks": 3, "planner_latency_ms": {"p50": 5.0, "p99": 9.0}},
                   "abrupt_deceleration_events": [{"id": "a", "t": 1.0}]}
        (task.path / "metrics.json").write_text(json.dumps(metrics))
        (task.path / "timeseries.csv").write_text(
            "time_s,active_vehicles,mean_time_loss_s,mean_speed_mps,vehicles_arrived,vehicles_waiting_to_enter\n"
            "10.0,5,1.0,10.0,0,0\n20.0,8,2.0,9.0,1,0\n")
        return RowOutcome(task.name, True, 0.1, 0)


def _tasks(tmp_path: Path, controllers=("dsip", "fixed-time"), seeds=(0, 1)) -> list[RowTask]:
    c = parse_campaign({"layouts": [4], "densities": ["MinD"], "controllers": list(controllers),
                        "seeds": list(seeds), "duration_s": 20})
    return [RowTask.of(r, tmp_path, lockstep_timeout_s=30.0) for r in c.rows()]


def test_a_row_task_runs_dsip_run_with_its_settings(tmp_path: Path) -> None:
    c = parse_campaign({"layouts": [6], "densities": ["HigD"], "controllers": ["dsip-batch"], "seeds": [3],
                        "demand_scales": [0.5], "duration_s": 60})
    (task,) = [RowTask.of(r, tmp_path, lockstep_timeout_s=30.0, extra_planner_params=["torch_threads:=1"])
               for r in c.rows()]
    argv = task.argv("python")
    assert argv[:4] == ["python", "-m", "dsip_ros", "run"]
    flags = dict(zip(argv[4::2], argv[5::2], strict=False))
    assert (flags["--layout"], flags["--density"], flags["--controller"], flags["--seed"]) == (
        "6", "HigD", "dsip", "3")
    assert flags["--demand-scale"] == "0.5"
    assert flags["--out"] == str(tmp_path.resolve() / "L6-HigD-s3-dsip-batch-60s-x0.5")
    assert argv.count("--planner-param") == 2 and "window_policy:=batch" in argv
    assert task.expected_config()["planner_params"] == {"window_policy": "batch", "torch_threads": 1}


def test_finished_rows_are_skipped_and_changed_ones_run_again(tmp_path: Path) -> None:
    tasks = _tasks(tmp_path)
    runner = FakeRunner()
    done = []
    first = Engine(ThreadBackend(runner, workers=2)).run(tasks, on_finished=lambda t, o: done.append(t.name))
    assert sorted(runner.calls) == sorted(t.name for t in tasks) == sorted(done)
    assert not first.failed and not first.skipped
    assert all(row_status(t) is None for t in tasks)

    runner.calls.clear()
    again = Engine(ThreadBackend(runner, workers=2)).run(tasks)
    assert runner.calls == [] and sorted(again.skipped) == sorted(t.name for t in tasks)

    # a row whose run_config differs from its settings, and one whose run stopped early, run again
    changed, stopped = tasks[0], tasks[1]
    config = json.loads((changed.path / "run_config.json").read_text())
    config["planner_params"] = {"use_cbs": False}
    (changed.path / "run_config.json").write_text(json.dumps(config))
    assert "planner_params" in row_status(changed)
    metrics = json.loads((stopped.path / "metrics.json").read_text())
    (stopped.path / "metrics.json").write_text(json.dumps({**metrics, "completed": False}))
    assert "completed false" in row_status(stopped)
    third = Engine(ThreadBackend(runner, workers=1)).run(tasks)
    assert sorted(runner.calls) == sorted([changed.name, stopped.name]) and len(third.skipped) == 2

    runner.calls.clear()
    Engine(ThreadBackend(runner, workers=2)).run(tasks, force=True)
    assert len(runner.calls) == len(tasks)


def test_a_failing_row_is_retried_once_then_reported_and_never_stops_the_others(tmp_path: Path) -> None:
    tasks = _tasks(tmp_path, seeds=(0, 1, 2))
    flaky, broken = tasks[0].name, tasks[3].name
    runner = FakeRunner(fail={flaky: 1, broken: 5})
    out = Engine(ThreadBackend(runner, workers=2)).run(tasks)
    assert runner.calls.count(flaky) == 2 and runner.calls.count(broken) == 2
    assert [r.name for r in out.failed] == [broken]
    assert sorted(r.name for r in out.finished) == sorted(t.name for t in tasks if t.name != broken)
    assert "bridge died: boom" in out.failed[0].log_tail
    report = engine.failure_report(out.failed, tmp_path)
    assert broken in report and "dsip run exited with 2" in report and "bridge died: boom" in report


def test_a_runner_that_raises_counts_as_a_failure(tmp_path: Path) -> None:
    def crash(task: RowTask) -> RowOutcome:
        raise RuntimeError("worker lost")

    (task,) = _tasks(tmp_path, controllers=("fixed-time",), seeds=(0,))
    out = Engine(ThreadBackend(crash, workers=1)).run([task])
    assert [r.name for r in out.failed] == [task.name] and "worker lost" in out.failed[0].message


def test_the_progress_lines_count_done_running_and_failed(tmp_path: Path) -> None:
    import io

    stream = io.StringIO()
    tasks = _tasks(tmp_path, controllers=("fixed-time",))
    runner = FakeRunner(fail={tasks[1].name: 5})
    Engine(ThreadBackend(runner, workers=1), progress=engine.Progress(True, stream)).run(tasks)
    text = stream.getvalue()
    assert f"done {tasks[0].name}" in text and f"failed {tasks[1].name}" in text
    assert f"FAILED {tasks[1].name} twice" in text and "failed 1" in text and "ETA" in text


@pytest.fixture()
def fake_ray(monkeypatch):
    """``dsip experiments`` with the fake runner on threads in place of Ray."""
    runner = FakeRunner()
    monkeypatch.setattr(engine, "RayBackend",
                        lambda workers=None, address=None: ThreadBackend(runner, workers or 2))
    return runner


def test_experiments_writes_tidy_results_and_resumes(tmp_path: Path, fake_ray, capsys) -> None:
    f = tmp_path / "c.toml"
    out = tmp_path / "out"
    f.write_text(f'layouts = [4]\ndensities = ["MinD"]\ncontrollers = ["fixed-time"]\nseeds = [0, 1]\n'
                 f'duration_s = 20\nout = "{out}"\n')
    assert cli.main(["experiments", str(f)]) == 0
    df = pd.read_parquet(out / "results.parquet")
    assert len(df) == 2 and list(df["seed"]) == [0, 1]
    assert list(df.columns[:7]) == ["layout", "density", "demand_scale", "demand_reading", "controller",
                                    "seed", "duration_s"]
    row = df.iloc[0]
    assert (row["commit"], bool(row["dirty"]), row["python"], row["pkg.numpy"], row["machine.cpus"]) == (
        "abc1234", False, "3.11.7", "2.4", 2)
    assert row["planner.fallbacks"] == 3 and row["planner.planner_latency_ms.p50"] == 5.0
    assert json.loads(row["abrupt_deceleration_events"]) == [{"id": "a", "t": 1.0}]
    assert row["vehicles_due"] == 100 and row["waiting_share"] == pytest.approx(0.02)
    assert len(pd.read_csv(out / "results.csv")) == 2
    assert len(pd.read_parquet(out / "timeseries.parquet")) == 4
    assert len(fake_ray.calls) == 2
    assert cli.main(["experiments", str(f)]) == 0
    assert len(fake_ray.calls) == 2, "finished rows must not run again"
    assert "2 skipped" in capsys.readouterr().err
