"""Processes for ``dsip replay --with-planner``: a planner and a recorder on a private domain.

No rclpy here: this module only starts, watches and stops OS processes.
"""

from __future__ import annotations

import collections
import contextlib
import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from dsip_ros.launcher import die_with_parent


class ReplanError(RuntimeError):
    """A process of the re-planning setup failed to start or died."""


def default_planner_command() -> list[str]:
    """``dsip-planner`` (planner_node.node) with sim time; ReplanError when it is not there."""
    try:
        spec = importlib.util.find_spec("planner_node.node")
    except (ImportError, ValueError):
        spec = None
    if spec is None:
        raise ReplanError(
            "--with-planner needs the planner node (planner_node.node, the `dsip-planner` executable), "
            "which is not in this installation yet; pass --planner-cmd 'COMMAND ...' to re-plan with "
            "another planner process"
        )
    return [sys.executable, "-m", "planner_node.node", "--ros-args", "-p", "use_sim_time:=true"]


class Child:
    """One supervised child process (own process group; a thread drains its output)."""

    def __init__(self, name: str, argv: Sequence[str], env: dict[str, str]) -> None:
        self.name = name
        self.lines: collections.deque[str] = collections.deque(maxlen=200)
        self._seen = threading.Condition()
        try:
            self.proc = subprocess.Popen(
                list(argv), env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                start_new_session=True, preexec_fn=die_with_parent(),
            )
        except OSError as exc:
            raise ReplanError(f"cannot start the {name} ({argv[0]}): {exc}") from exc
        self._reader = threading.Thread(target=self._drain, daemon=True)
        self._reader.start()

    def _drain(self) -> None:
        stream = self.proc.stdout
        if stream is None:
            return
        for line in stream:
            with self._seen:
                self.lines.append(line.rstrip())
                self._seen.notify_all()
        with self._seen:
            self._seen.notify_all()

    def wait_for_line(self, text: str, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        with self._seen:
            while not any(text in line for line in self.lines):
                left = deadline - time.monotonic()
                if left <= 0 or (self.proc.poll() is not None and not self._reader.is_alive()):
                    raise ReplanError(
                        f"the {self.name} did not print {text!r} within {timeout_s} s; {self.tail()}"
                    )
                self._seen.wait(timeout=min(left, 0.2))

    def check_alive(self) -> None:
        if self.proc.poll() is not None:
            self._reader.join(timeout=2)
            raise ReplanError(f"the {self.name} exited with code {self.proc.returncode}; {self.tail()}")

    def tail(self) -> str:
        return "last output: " + (" | ".join(list(self.lines)[-8:]) or "(none)")

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGINT, then SIGKILL after ``timeout_s``; returns the exit code. Idempotent."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(timeout=timeout_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        self._reader.join(timeout=5)
        return self.proc.returncode


def recorder_command(output: Path) -> list[str]:
    return [sys.executable, "-m", "dsip_ros.bag.recorder_node", "--output", str(output),
            "--custom", "replayed_by=dsip replay --with-planner"]
