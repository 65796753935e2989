"""`dsip run` supervision: a killed child gives a clear error naming it; Ctrl-C stops cleanly;
no process of the run survives either way."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[2]
# the `dsip` entry point (not `python -m dsip_ros.cli`, whose __main__ copy of CliError is a different class)
DSIP = (sys.executable, "-c", "from dsip_ros.cli import main; raise SystemExit(main())")


def processes_mentioning(text: str) -> dict[int, str]:
    found = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit() or int(entry) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{entry}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd:
            found[int(entry)] = cmd
    return found


def start_run(out: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [*DSIP, "run", "--controller", "fixed-time", "--duration", "900", "--out", str(out),
         "--no-progress"],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def wait_for_progress(out: Path, proc: subprocess.Popen, timeout_s: float = 90) -> None:
    log = out / "logs" / "bridge.log"
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            pytest.fail(f"dsip run ended early: {proc.communicate()}")
        if log.exists() and "PROGRESS" in log.read_text():
            return
        time.sleep(0.2)
    proc.kill()
    pytest.fail("the bridge never reported progress")


def assert_no_orphans(out: Path) -> None:
    deadline = time.monotonic() + 10
    while processes_mentioning(str(out)) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert not processes_mentioning(str(out)), processes_mentioning(str(out))


def test_killed_executor_host_is_named_and_nothing_survives(tmp_path: Path) -> None:
    out = tmp_path / "killed"
    proc = start_run(out)
    try:
        wait_for_progress(out, proc)
        hosts = [pid for pid, cmd in processes_mentioning(str(out)).items() if "vehicle_agents.host" in cmd]
        assert len(hosts) == 1, hosts
        os.kill(hosts[0], signal.SIGKILL)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 2, stderr
    assert "executor_host_0" in stderr and "killed by SIGKILL" in stderr, stderr
    assert "HOST READY" in stderr, "the error must show the child's last output lines"
    assert_no_orphans(out)


def test_ctrl_c_stops_cleanly_and_writes_partial_metrics(tmp_path: Path) -> None:
    out = tmp_path / "interrupted"
    proc = start_run(out)
    try:
        wait_for_progress(out, proc)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["completed"] is False and 0 < m["simulated_s"] < 900
    assert_no_orphans(out)
