"""--with-planner plumbing: a clear error without a planner; children are supervised."""

from __future__ import annotations

import importlib.util
import sys

import pytest

from dsip_ros.bag import replan


def test_missing_planner_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    with pytest.raises(replan.ReplanError, match="needs the planner node") as info:
        replan.default_planner_command()
    assert "--planner-cmd" in str(info.value)


def test_child_output_wait_and_death_are_reported() -> None:
    env = {"PATH": "/usr/bin:/bin"}
    child = replan.Child("helper", [sys.executable, "-c", "print('hello READY', flush=True)"], env)
    child.wait_for_line("READY", 20)
    child.proc.wait(timeout=20)
    assert child.stop() == 0   # idempotent on an exited child
    sleeper = replan.Child("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"], env)
    assert sleeper.stop(timeout_s=10) != 0 and sleeper.proc.poll() is not None
    dead = replan.Child("planner", [sys.executable, "-c", "import sys; print('boom'); sys.exit(3)"], env)
    dead.proc.wait(timeout=20)
    with pytest.raises(replan.ReplanError, match=r"exited with code 3.*boom"):
        dead.check_alive()
    with pytest.raises(replan.ReplanError, match="did not print"):
        dead.wait_for_line("NEVER", 1)
