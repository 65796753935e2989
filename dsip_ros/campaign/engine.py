"""Run a campaign's rows as Ray tasks, each a real ``dsip run`` subprocess.

Every row is a ``@ray.remote(num_cpus=1)`` task that starts ``python -m dsip_ros run`` for its
settings with its own output folder (``dsip run`` reserves its own ROS domain) and keeps the
run's output as ``DIR/run.log``. The driver (``Engine``):

- skips a row whose ``metrics.json`` is complete and whose ``run_config.json`` matches the row
  (``row_status``), so a campaign can be stopped and started again and only runs what is missing;
- keeps at most ``workers`` rows running (a local Ray instance is sized to them; one joined with
  ``address`` has its own CPUs, ``workers`` then only caps the rows in flight);
- retries a failed row once; a row that fails twice is reported with the tail of its log and
  never stops the others;
- shows rows done, running, failed and the ETA (rich on a terminal, a line per row otherwise);
- on Ctrl-C (or SIGTERM) cancels the running tasks, which stop their ``dsip run`` with SIGTERM
  (it then stops its own children), waits for them, and shuts Ray down. A ``dsip run`` whose
  task's worker dies anyway gets SIGTERM from the kernel (``PR_SET_PDEATHSIG``).

The runner (``run_row``) and the backend are parameters, so the scheduling, resumption and
retries are tested with a fake runner on threads (``ThreadBackend``), without SUMO or Ray.
"""

from __future__ import annotations

import collections
import concurrent.futures
import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dsip_ros.campaign.spec import Row, planner_param_pairs

LOG_NAME = "run.log"
LOG_TAIL_LINES = 30
ATTEMPTS = 2                      # a failed row runs once more, then is reported
POLL_S = 0.2
STOP_GRACE_S = 60.0               # a dsip run asked to stop gets this long before SIGKILL
CANCEL_WAIT_S = 90.0              # the driver waits this long for cancelled rows to stop
OBJECT_STORE_BYTES = 200 * 1024**2   # results are small: keep Ray's shared memory small
# the settings of run_config.json a finished row must match to be kept
MATCHED_CONFIG_KEYS = ("layout", "density", "controller", "seed", "duration_s", "demand_scale",
                       "demand_reading", "planner_params", "lockstep_timeout_s")


@dataclass(frozen=True)
class RowTask:
    """What a worker needs to run one row (plain values: it travels to Ray workers)."""

    name: str
    out_dir: str                       # absolute
    layout: int
    density: str
    demand_scale: float
    demand_reading: str
    seed: int
    variant: str                       # the rows' controller column (dsip-batch, ...)
    controller: str                    # what dsip run starts (dsip, fixed-time, ...)
    planner_params: tuple[str, ...]
    duration_s: float
    lockstep_timeout_s: float
    root: str | None = None            # the checkout to run from, where it exists on the worker
    omp_num_threads: str | None = None  # the driver's (Ray sets its own in workers)

    @classmethod
    def of(cls, row: Row, out_root: Path, *, lockstep_timeout_s: float,
           extra_planner_params: Sequence[str] = ()) -> RowTask:
        params = tuple(row.variant.planner_params)
        if row.variant.controller == "dsip":
            params += tuple(extra_planner_params)
        from dsip_ros.provenance import PACKAGE_ROOT

        return cls(name=row.name, out_dir=str(Path(out_root).resolve() / row.name), layout=row.layout,
                   density=row.density, demand_scale=row.demand_scale, demand_reading=row.demand_reading,
                   seed=row.seed, variant=row.variant.name, controller=row.variant.controller,
                   planner_params=params, duration_s=float(row.duration_s),
                   lockstep_timeout_s=float(lockstep_timeout_s), root=str(PACKAGE_ROOT),
                   omp_num_threads=os.environ.get("OMP_NUM_THREADS"))

    @property
    def path(self) -> Path:
        return Path(self.out_dir)

    def argv(self, python: str = sys.executable) -> list[str]:
        argv = [python, "-m", "dsip_ros", "run", "--layout", str(self.layout), "--density", self.density,
                "--demand-scale", repr(self.demand_scale), "--demand-reading", self.demand_reading,
                "--controller", self.controller, "--seed", str(self.seed),
                "--duration", repr(self.duration_s),
                "--lockstep-timeout", repr(self.lockstep_timeout_s), "--out", self.out_dir,
                "--no-progress", "--json"]
        for p in self.planner_params:
            argv += ["--planner-param", p]
        return argv

    def expected_config(self) -> dict[str, Any]:
        """The run_config.json values a finished run of this row has."""
        return {"layout": self.layout, "density": self.density, "controller": self.controller,
                "seed": self.seed, "duration_s": self.duration_s, "demand_scale": self.demand_scale,
                "demand_reading": self.demand_reading,
                "planner_params": planner_param_pairs(self.planner_params),
                "lockstep_timeout_s": self.lockstep_timeout_s}


@dataclass(frozen=True)
class RowOutcome:
    name: str
    ok: bool
    wall_s: float = 0.0
    returncode: int | None = None
    message: str = ""                  # why it failed
    log_tail: str = ""


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


# what a run_config.json from before a setting existed ran with
LEGACY_DEFAULTS = {"demand_scale": 1.0, "demand_reading": "lanes-per-direction", "planner_params": {}}


def _differences(expected: dict, config: dict, *, present_only: bool = False) -> list[str]:
    keys = [k for k in MATCHED_CONFIG_KEYS if not present_only or k in config]
    return [k for k in keys if config.get(k, LEGACY_DEFAULTS.get(k)) != expected[k]]


def row_status(task: RowTask) -> str | None:
    """None when the row has finished with these settings (keep it); else why it must run."""
    metrics = _read_json(task.path / "metrics.json")
    if not isinstance(metrics, dict):
        return "no metrics.json"
    if metrics.get("completed") is False:
        return "its run stopped before the end (metrics.json: completed false)"
    config = _read_json(task.path / "run_config.json")
    if not isinstance(config, dict):
        return "no readable run_config.json"
    expected = task.expected_config()
    differs = _differences(expected, config)
    if differs:
        return "run_config.json differs in " + ", ".join(
            f"{k} ({config.get(k, LEGACY_DEFAULTS.get(k))!r}, not {expected[k]!r})" for k in differs)
    return None


def row_usable(task: RowTask) -> bool:
    """Whether the row's figures go into the tables: a metrics.json of a run that completed and,
    where its run_config.json can be read, of these settings (rows from before run_config.json
    are kept; they show as of no recorded commit)."""
    metrics = _read_json(task.path / "metrics.json")
    if not isinstance(metrics, dict) or metrics.get("completed") is False:
        return False
    config = _read_json(task.path / "run_config.json")
    return not isinstance(config, dict) or not _differences(task.expected_config(), config,
                                                             present_only=True)


def log_tail(path: Path, lines: int = LOG_TAIL_LINES) -> str:
    try:
        with open(path, errors="replace") as fh:
            return "".join(collections.deque(fh, maxlen=lines))
    except OSError:
        return ""


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM (dsip run stops its children and exits), SIGKILL to its group after the grace."""
    with contextlib.suppress(ProcessLookupError):
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=STOP_GRACE_S)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def run_row(task: RowTask) -> RowOutcome:
    """Run one row as a ``dsip run`` subprocess (the Ray task's body); its output to DIR/run.log
    (the previous attempt's kept as run.1.log). An interrupt (Ray's cancel) stops the run first."""
    from dsip_ros.launcher import die_with_parent

    out = task.path
    out.mkdir(parents=True, exist_ok=True)
    log = out / LOG_NAME
    if log.exists():
        log.replace(out / "run.1.log")
    env = dict(os.environ)
    root = task.root if task.root and (Path(task.root) / "dsip_ros").is_dir() else None
    if root:
        env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    if task.omp_num_threads is None:
        env.pop("OMP_NUM_THREADS", None)
    else:
        env["OMP_NUM_THREADS"] = task.omp_num_threads
    start = time.monotonic()
    with open(log, "w") as fh:
        fh.write("$ " + " ".join(task.argv()) + "\n")
        fh.flush()
        proc = subprocess.Popen(task.argv(), stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=env, cwd=root, start_new_session=True, preexec_fn=die_with_parent())
        try:
            # polled, not a blocking wait: Ray's cancel raises KeyboardInterrupt between bytecodes
            while (code := proc.poll()) is None:
                time.sleep(POLL_S)
        except BaseException:
            _stop(proc)
            raise
    wall = time.monotonic() - start
    if code != 0:
        return RowOutcome(task.name, False, wall, code, f"dsip run exited with {code}", log_tail(log))
    why = row_status(task)
    if why is not None:
        return RowOutcome(task.name, False, wall, code, f"dsip run exited 0 but {why}", log_tail(log))
    return RowOutcome(task.name, True, wall, code)


Runner = Callable[[RowTask], RowOutcome]


# --- backends: where the rows run --------------------------------------------------------------

class ThreadBackend:
    """Rows on threads of this process (tests, with a fake runner)."""

    def __init__(self, runner: Runner = run_row, workers: int = 1) -> None:
        self.runner = runner
        self.capacity = max(1, workers)
        self._pool: concurrent.futures.ThreadPoolExecutor | None = None

    def start(self) -> None:
        self._pool = concurrent.futures.ThreadPoolExecutor(self.capacity)

    def submit(self, task: RowTask):
        assert self._pool is not None
        return self._pool.submit(self.runner, task)

    def wait(self, handles: list, timeout: float) -> list[tuple[Any, RowOutcome]]:
        done, _ = concurrent.futures.wait(handles, timeout=timeout,
                                          return_when=concurrent.futures.FIRST_COMPLETED)
        out = []
        for h in done:
            try:
                out.append((h, h.result()))
            except Exception as exc:
                out.append((h, RowOutcome("", False, message=f"the row's task failed: {exc!r}")))
        return out

    def cancel(self, handles: list) -> None:
        for h in handles:
            h.cancel()

    def wait_stopped(self, handles: list, timeout: float) -> None:
        concurrent.futures.wait(handles, timeout=timeout)

    def shutdown(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)


class RayBackend:
    """Rows as ``@ray.remote(num_cpus=1)`` tasks on a local Ray instance (``address`` None, sized to
    ``workers`` or the CPUs) or on a cluster (``auto``, ``ray://host:10001``)."""

    def __init__(self, runner: Runner = run_row, workers: int | None = None,
                 address: str | None = None) -> None:
        self.runner = runner
        self.workers = workers
        self.address = address
        self.capacity = 1
        self._remote = None

    def start(self) -> None:
        import logging

        import ray

        from dsip_ros.provenance import PACKAGE_ROOT

        common = {"logging_level": logging.WARNING, "log_to_driver": False}
        if self.address is None:
            cpus = self.workers or os.cpu_count() or 1
            # its workers import this checkout (a worktree's, not only what is installed): through
            # the environment they inherit, not a runtime_env, so the workers Ray starts with the
            # instance take the first rows (a runtime_env's are started on the first row, late)
            root = str(PACKAGE_ROOT)
            paths = os.environ.get("PYTHONPATH", "").split(os.pathsep)
            if root not in paths:
                os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (root, *paths) if p)
            # "local": a new instance of our own, never one another campaign started on this machine
            ray.init(address="local", num_cpus=cpus, include_dashboard=False,
                     object_store_memory=OBJECT_STORE_BYTES, **common)
            self.capacity = cpus
        else:
            ray.init(address=self.address, **common)
            cluster = int(ray.cluster_resources().get("CPU", 1))
            self.capacity = min(self.workers, cluster) if self.workers else cluster
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_task)

    def submit(self, task: RowTask):
        return self._remote.remote(self.runner, task)

    def wait(self, handles: list, timeout: float) -> list[tuple[Any, RowOutcome]]:
        import ray

        ready, _ = ray.wait(handles, num_returns=1, timeout=timeout)
        out = []
        for h in ready:
            try:
                out.append((h, ray.get(h)))
            except Exception as exc:      # RayTaskError, WorkerCrashedError, TaskCancelledError ...
                out.append((h, RowOutcome("", False, message=f"the row's Ray task failed: "
                                                             f"{type(exc).__name__}: {exc}".strip())))
        return out

    def cancel(self, handles: list) -> None:
        import ray

        for h in handles:
            with contextlib.suppress(Exception):
                ray.cancel(h, force=False)        # KeyboardInterrupt in the task: it stops its run

    def wait_stopped(self, handles: list, timeout: float) -> None:
        import ray

        with contextlib.suppress(Exception):
            ray.wait(handles, num_returns=len(handles), timeout=timeout)

    def shutdown(self) -> None:
        import ray

        if ray.is_initialized():
            ray.shutdown()


def _task(runner: Runner, task: RowTask) -> RowOutcome:
    """The Ray task's body (a module function: workers import it)."""
    return runner(task)


# --- progress ------------------------------------------------------------------------------------

@dataclass
class Tally:
    total: int
    skipped: int = 0
    done: int = 0
    failed: int = 0
    retried: int = 0
    running: int = 0
    started: float = field(default_factory=time.monotonic)
    walls: list[float] = field(default_factory=list)

    def eta_s(self, capacity: int) -> float | None:
        """What is left (rows queued and running) times the mean row so far, over the workers."""
        left = self.total - self.done - self.failed
        if not self.walls or left <= 0:
            return None if left > 0 else 0.0
        mean = sum(self.walls) / len(self.walls)
        return max(0.0, left * mean / max(1, capacity) - (mean / 2 if self.running else 0.0))


def _duration(s: float | None) -> str:
    if s is None:
        return "?"
    s = round(s)
    return f"{s // 3600}h{s % 3600 // 60:02d}m" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


class Progress:
    """Rows done / running / failed and the ETA; rich's bar on a terminal, lines otherwise."""

    def __init__(self, enabled: bool = True, stream=None) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self._rich = None
        self._task = None

    def start(self, tally: Tally) -> None:
        if not self.enabled:
            return
        if tally.skipped:
            print(f"{tally.skipped} row(s) already finished with these settings: skipped",
                  file=self.stream, flush=True)
        if self.stream.isatty():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn
            from rich.progress import Progress as RichProgress

            self._rich = RichProgress(TextColumn("campaign"), BarColumn(), MofNCompleteColumn(),
                                      TextColumn("{task.fields[status]}"), TimeElapsedColumn(),
                                      TextColumn("ETA {task.fields[eta]}"),
                                      console=Console(file=self.stream), transient=False)
            self._rich.start()
            self._task = self._rich.add_task("rows", total=tally.total, status="", eta="?")

    def update(self, tally: Tally, capacity: int, event: str | None = None) -> None:
        if not self.enabled:
            return
        status = f"running {tally.running}, failed {tally.failed}" + (
            f", retried {tally.retried}" if tally.retried else "")
        eta = _duration(tally.eta_s(capacity))
        if self._rich is not None:
            self._rich.update(self._task, completed=tally.done + tally.failed, status=status, eta=eta)
            if event:
                self._rich.console.print(event)
        elif event:
            print(f"[{tally.done + tally.failed}/{tally.total}] {event}; {status}; ETA {eta}",
                  file=self.stream, flush=True)

    def stop(self) -> None:
        if self._rich is not None:
            self._rich.stop()
            self._rich = None


# --- the driver ----------------------------------------------------------------------------------

@dataclass
class CampaignOutcome:
    finished: list[RowOutcome]
    skipped: list[str]
    failed: list[RowOutcome]
    interrupted: bool = False
    wall_s: float = 0.0             # from the first row submitted to the last finished


class Engine:
    """Runs row tasks on a backend: skip finished rows, cap the rows in flight, retry once,
    report failures, stop cleanly on Ctrl-C."""

    def __init__(self, backend, *, progress: Progress | None = None, poll_s: float = 0.5) -> None:
        self.backend = backend
        self.progress = progress or Progress(enabled=False)
        self.poll_s = poll_s

    def run(self, tasks: Iterable[RowTask], *, force: bool = False,
            on_finished: Callable[[RowTask, RowOutcome], None] | None = None) -> CampaignOutcome:
        tasks = list(tasks)
        skipped, todo = [], collections.deque()
        for t in tasks:
            if not force and row_status(t) is None:
                skipped.append(t.name)
            else:
                todo.append(t)
        tally = Tally(total=len(todo), skipped=len(skipped))
        outcome = CampaignOutcome([], skipped, [])
        if not todo:
            self.progress.start(tally)
            return outcome
        attempts: collections.Counter[str] = collections.Counter()
        inflight: dict[Any, RowTask] = {}
        t0 = time.monotonic()
        try:
            self.backend.start()
            self.progress.start(tally)
            t0 = time.monotonic()
            while todo or inflight:
                while todo and len(inflight) < self.backend.capacity:
                    t = todo.popleft()
                    inflight[self.backend.submit(t)] = t
                tally.running = len(inflight)
                self.progress.update(tally, self.backend.capacity)
                for handle, result in self.backend.wait(list(inflight), self.poll_s):
                    t = inflight.pop(handle)
                    tally.running = len(inflight)
                    attempts[t.name] += 1
                    if not result.name:
                        result = RowOutcome(t.name, False, result.wall_s, result.returncode, result.message,
                                            log_tail(t.path / LOG_NAME))
                    if result.ok:
                        tally.done += 1
                        tally.walls.append(result.wall_s)
                        outcome.finished.append(result)
                        if on_finished is not None:
                            try:
                                on_finished(t, result)
                            except Exception as exc:     # the tables are rebuilt at the end
                                print(f"could not update the results after {t.name}: {exc!r}",
                                      file=sys.stderr, flush=True)
                        event = f"done {t.name} ({_duration(result.wall_s)})"
                    elif attempts[t.name] < ATTEMPTS:
                        tally.retried += 1
                        todo.append(t)
                        event = f"failed {t.name} ({result.message}): running it once more"
                    else:
                        tally.failed += 1
                        outcome.failed.append(result)
                        event = f"FAILED {t.name} twice ({result.message}); see {t.path / LOG_NAME}"
                    self.progress.update(tally, self.backend.capacity, event)
        except KeyboardInterrupt:
            outcome.interrupted = True
            self.progress.stop()
            print(f"interrupted: stopping {len(inflight)} running row(s) ...", file=sys.stderr, flush=True)
            self.backend.cancel(list(inflight))
            self.backend.wait_stopped(list(inflight), CANCEL_WAIT_S)
        finally:
            outcome.wall_s = time.monotonic() - t0
            self.progress.stop()
            self.backend.shutdown()
        return outcome


def failure_report(failed: Sequence[RowOutcome], out_root: Path) -> str:
    """Each failed row: why, where its log is, and the log's tail."""
    parts = []
    for r in failed:
        tail = "\n".join(f"    {line}" for line in r.log_tail.rstrip().splitlines()) or "    (no output)"
        parts.append(f"{r.name}: {r.message} (log: {Path(out_root) / r.name / LOG_NAME}); its last lines:\n"
                     f"{tail}")
    return "\n\n".join(parts)
