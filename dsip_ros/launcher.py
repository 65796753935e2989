"""Process supervision for a dsip-ros deployment (our stand-in for ros2 launch).

Every node runs as its own OS process in its own process group (``start_new_session``), so that
stopping a child also stops anything it started and a Ctrl-C in the terminal reaches only the
launcher, which then stops the children in order. On Linux each child also gets SIGTERM when the
launcher dies, however it dies (``prctl(PR_SET_PDEATHSIG)``): a SIGKILLed launcher's children
left running would join a later run on the same ROS domain. The signal follows the
thread that started the child, so children are started from the main thread only. Each child's
merged stdout/stderr is read by a thread into a bounded buffer (for "last output lines" in
errors), a log file, and an optional line callback (progress). No rclpy here.
"""

from __future__ import annotations

import collections
import contextlib
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

LAST_LINES = 25


class LaunchError(RuntimeError):
    """A child could not be started, died, or did not become ready."""


class ChildFailedError(LaunchError):
    def __init__(self, name: str, returncode: int | None, last_lines: Sequence[str], why: str) -> None:
        self.name = name
        self.returncode = returncode
        self.last_lines = tuple(last_lines)
        tail = "\n".join(f"    {line}" for line in self.last_lines) or "    (no output)"
        code = "still running" if returncode is None else _describe_returncode(returncode)
        super().__init__(f"{name} {why} ({code}); its last output lines:\n{tail}")


def _describe_returncode(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


@dataclass(frozen=True)
class ChildSpec:
    """One process to start: its name (for messages and the log file) and its argv."""

    name: str
    argv: tuple[str, ...]
    ready_marker: str | None = None    # a line prefix that says the child is up

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ValueError(f"child name must be a non-empty file-name-safe string, got {self.name!r}")
        if not self.argv:
            raise ValueError(f"child {self.name!r} has an empty command line")


PR_SET_PDEATHSIG = 1      # linux/prctl.h


def die_with_parent(sig: int = signal.SIGTERM) -> Callable[[], None] | None:
    """A ``preexec_fn`` that makes the child receive ``sig`` when this process dies (Linux; None
    elsewhere). If this process is already gone when the child sets it up, the child signals
    itself. Call it in the thread that starts the child, and keep that thread alive."""
    if not sys.platform.startswith("linux"):
        return None
    libc = ctypes.CDLL(None, use_errno=True)      # looked up before the fork, not in the child
    prctl = libc.prctl
    parent = os.getpid()

    def set_up() -> None:
        if prctl(PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0 and os.getppid() != parent:
            os.kill(os.getpid(), sig)

    return set_up


class Child:
    """A started child process and the reader thread of its output."""

    def __init__(self, spec: ChildSpec, env: Mapping[str, str], log_dir: Path | None,
                 on_line: Callable[[str, str], None] | None, cwd: Path | None = None,
                 append_log: bool = False) -> None:
        self.spec = spec
        self.lines: collections.deque[str] = collections.deque(maxlen=LAST_LINES)
        self.ready = threading.Event()
        self._on_line = on_line
        mode = "a" if append_log else "w"
        self._log = open(log_dir / f"{spec.name}.log", mode) if log_dir is not None else None  # noqa: SIM115
        try:
            self.proc = subprocess.Popen(
                list(spec.argv), env=dict(env), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                stdin=subprocess.DEVNULL, text=True, bufsize=1, start_new_session=True,
                cwd=str(cwd) if cwd else None, preexec_fn=die_with_parent(),
            )
        except OSError as exc:
            if self._log is not None:
                self._log.close()
            raise LaunchError(f"could not start {spec.name} ({' '.join(spec.argv)}): {exc}") from exc
        self._reader = threading.Thread(target=self._read, name=f"read-{spec.name}", daemon=True)
        self._reader.start()

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def pid(self) -> int:
        return self.proc.pid

    def _read(self) -> None:
        stream = self.proc.stdout
        if stream is None:
            return
        for raw in stream:
            line = raw.rstrip("\n")
            self.lines.append(line)
            if self._log is not None:
                self._log.write(raw)
                self._log.flush()
            if self.spec.ready_marker and line.startswith(self.spec.ready_marker):
                self.ready.set()
            if self._on_line is not None:
                with contextlib.suppress(Exception):  # a display problem must not kill the reader
                    self._on_line(self.name, line)
        if self._log is not None:
            self._log.close()

    def poll(self) -> int | None:
        return self.proc.poll()

    def signal_group(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.proc.pid, sig)

    def wait(self, timeout_s: float) -> int | None:
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def finish_reading(self, timeout_s: float = 2.0) -> None:
        self._reader.join(timeout=timeout_s)

    def failure(self, why: str) -> ChildFailedError:
        self.finish_reading(1.0)
        return ChildFailedError(self.name, self.poll(), list(self.lines), why)


class Supervisor:
    """Starts children, watches them, and stops them all (in reverse start order unless told)."""

    def __init__(self, env: Mapping[str, str], log_dir: Path | None = None,
                 on_line: Callable[[str, str], None] | None = None, cwd: Path | None = None) -> None:
        self.env = dict(env)
        self.log_dir = log_dir
        if log_dir is not None:
            log_dir.mkdir(parents=True, exist_ok=True)
        self.on_line = on_line
        self.cwd = cwd
        self.children: list[Child] = []

    def start(self, spec: ChildSpec) -> Child:
        if any(c.name == spec.name for c in self.children):
            raise ValueError(f"a child named {spec.name!r} is already running")
        child = Child(spec, self.env, self.log_dir, self.on_line, self.cwd)
        self.children.append(child)
        return child

    def restart(self, child: Child) -> Child:
        """SIGKILL ``child``'s process group (a crash, as a fault injection makes one) and start it
        again with the same command line; its log goes on in the same file."""
        child.signal_group(signal.SIGKILL)
        child.wait(5.0)
        child.finish_reading()
        index = self.children.index(child)
        if self.log_dir is not None:
            with open(self.log_dir / f"{child.name}.log", "a") as log:
                log.write(f"--- {child.name} killed ({_describe_returncode(child.poll() or -9)}) and "
                          "restarted by the launcher ---\n")
        fresh = Child(child.spec, self.env, self.log_dir, self.on_line, self.cwd, append_log=True)
        self.children[index] = fresh
        return fresh

    def wait_ready(self, children: Sequence[Child], timeout_s: float) -> None:
        """Wait until every child printed its ready marker; a child that dies first is an error."""
        deadline = time.monotonic() + timeout_s
        for child in children:
            if child.spec.ready_marker is None:
                continue
            while not child.ready.wait(0.05):
                self.check_alive()
                if time.monotonic() > deadline:
                    raise child.failure(
                        f"did not report {child.spec.ready_marker!r} within {timeout_s:.0f} s"
                    )

    def check_alive(self, except_: Child | None = None) -> None:
        """Raise ChildFailedError for the first child that has exited (other than ``except_``)."""
        for child in self.children:
            if child is except_:
                continue
            code = child.poll()
            if code is not None:
                raise child.failure("exited unexpectedly")

    def run_until_exit(self, main: Child, poll_s: float = 0.1) -> int:
        """Block until ``main`` exits; raise when any other child exits first. Returns main's code."""
        while True:
            code = main.poll()
            if code is not None:
                main.finish_reading()
                return code
            self.check_alive(except_=main)
            time.sleep(poll_s)

    def stop(self, child: Child, grace_s: float = 10.0) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL the child's process group; returns its exit code."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if child.poll() is not None:
                break
            child.signal_group(sig)
            child.wait(wait_s)
        # anything left in the group (grandchildren) goes too
        child.signal_group(signal.SIGKILL)
        child.finish_reading()
        return child.poll()

    def stop_all(self, order: Sequence[Child] | None = None, grace_s: float = 10.0) -> None:
        children = list(order) if order is not None else list(reversed(self.children))
        children += [c for c in reversed(self.children) if c not in children]
        for child in children:
            self.stop(child, grace_s)

    def alive_pids(self) -> list[int]:
        return [c.pid for c in self.children if c.poll() is None]


def group_members(pgid: int) -> list[int]:
    """Live (not zombie) processes of process group ``pgid``, from /proc."""
    members = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        # "pid (comm) state ppid pgrp ...": comm may contain spaces, so split after the last ')'
        fields = stat[stat.rfind(")") + 2:].split()
        if len(fields) > 2 and fields[0] != "Z" and int(fields[2]) == pgid:
            members.append(int(entry))
    return members


def group_alive(pgid: int) -> bool:
    """Whether any live process of process group ``pgid`` still exists (zombies do not count)."""
    return bool(group_members(pgid))
