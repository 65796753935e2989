"""The Makefile's set-up says what to install when a system tool is missing."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_missing_python_names_what_to_install(tmp_path: Path) -> None:
    shutil.copy(ROOT / "Makefile", tmp_path / "Makefile")
    (tmp_path / "pyproject.toml").write_text("")
    result = subprocess.run(
        ["make", "-s", "setup", "PYTHON=/nonexistent/python3.11"], cwd=tmp_path,
        capture_output=True, text=True, check=False,
    )
    assert result.returncode != 0
    assert "needs Python 3.11" in result.stdout + result.stderr


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
def test_wrong_python_version_is_refused(tmp_path: Path) -> None:
    other = tmp_path / "python3.10"  # stands in for an interpreter whose version check fails
    other.write_text("#!/bin/sh\nexit 1\n")
    other.chmod(0o755)
    shutil.copy(ROOT / "Makefile", tmp_path / "Makefile")
    (tmp_path / "pyproject.toml").write_text("")
    result = subprocess.run(
        ["make", "-s", "setup", f"PYTHON={other}"], cwd=tmp_path, capture_output=True, text=True, check=False,
    )
    assert result.returncode != 0
    assert "Python 3.11" in result.stdout + result.stderr


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
@pytest.mark.parametrize("kernel", ["planner_node/intake/paths.py",
                                    "planner_node/coordination/conflict_kernels.py",
                                    "planner_node/safety/follow_kernels.py",
                                    "planner_node/safety/walk_kernel.py", "planner_node/safety/validity.py"])
def test_setup_compiles_the_kernels_again_when_one_changes(kernel: str) -> None:
    # a dry run as if the kernel's module had just changed: set-up would compile the kernels
    result = subprocess.run(["make", "-n", "-W", kernel, "setup"], cwd=ROOT, capture_output=True, text=True,
                            check=False)
    assert result.returncode == 0, result.stderr
    assert "walk_kernel.warm_up(); validity.warm_up()" in result.stdout
