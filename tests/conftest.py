"""Test harness: every test session gets its own ROS domain on loopback-only Fast DDS.

The session reserves a free ROS_DOMAIN_ID, writes the loopback Fast DDS profile (UDPv4 on
127.0.0.1, no shared memory) and sets the variables in this process before anything calls
``rclpy.init``; ``ros_env`` gives them to every process a test starts. Fast DDS shared-memory
leftovers are cleaned before and after the session.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from dsip_ros import dds

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session", autouse=True)
def dds_environment(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dds.DdsEnvironment]:
    dds.clean_shm_leftovers()
    with dds.reserved_domain(start=int(os.environ.get("DSIP_TEST_DOMAIN_START", "1"))) as domain_id:
        profile = dds.write_profile(tmp_path_factory.mktemp("dds"))
        env = dds.DdsEnvironment(domain_id=domain_id, profile_path=profile)
        saved = {k: os.environ.get(k) for k in env.variables()}
        os.environ.update(env.variables())
        try:
            yield env
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
    dds.clean_shm_leftovers()


@pytest.fixture()
def ros_env(dds_environment: dds.DdsEnvironment) -> dict[str, str]:
    """Environment for a child process on this session's loopback domain."""
    env = dds_environment.apply()
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.fixture()
def spawn(ros_env: dict[str, str]) -> Iterator:
    """Start ``python <script> args...`` (or any argv) on the session domain; all are killed at teardown."""
    procs: list[subprocess.Popen] = []

    def _spawn(argv: list[str], **kwargs) -> subprocess.Popen:
        if argv and argv[0].endswith(".py"):
            argv = [sys.executable, *argv]
        proc = subprocess.Popen(
            argv, env=kwargs.pop("env", ros_env), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
            text=True, cwd=kwargs.pop("cwd", REPO_ROOT), **kwargs,
        )
        procs.append(proc)
        return proc

    yield _spawn
    for proc in procs:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
