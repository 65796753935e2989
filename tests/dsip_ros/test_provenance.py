"""``source_revision``: the commit of a git checkout, marked dirty when tracked files changed."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from dsip_ros.provenance import source_revision

pytestmark = pytest.mark.skipif(shutil.which("git") is None, reason="needs git")


def _git(root: Path, *args: str) -> str:
    return subprocess.run(("git", "-C", str(root), *args), check=True, capture_output=True,
                          text=True).stdout.strip()


def _repo(tmp_path: Path) -> Path:
    _git(tmp_path, "init", "-q")
    (tmp_path / "a.txt").write_text("one\n")
    _git(tmp_path, "add", "a.txt")
    _git(tmp_path, "-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-q", "-m", "one")
    return tmp_path


def test_a_clean_checkout_gives_its_short_commit(tmp_path: Path) -> None:
    root = _repo(tmp_path)
    (root / "untracked.txt").write_text("runs and build outputs do not make it dirty\n")
    assert source_revision(root) == _git(root, "rev-parse", "--short", "HEAD")


def test_a_changed_tracked_file_marks_it_dirty(tmp_path: Path) -> None:
    root = _repo(tmp_path)
    (root / "a.txt").write_text("two\n")
    assert source_revision(root) == _git(root, "rev-parse", "--short", "HEAD") + "+dirty"


def test_outside_a_checkout_or_without_git_there_is_none(tmp_path: Path, monkeypatch) -> None:
    plain = tmp_path / "plain"
    plain.mkdir()
    monkeypatch.setenv("GIT_CEILING_DIRECTORIES", str(tmp_path))   # never find a repo above it
    assert source_revision(plain) is None
    (tmp_path / "repo").mkdir()
    root = _repo(tmp_path / "repo")
    monkeypatch.setenv("PATH", "")                                  # git not found at all
    assert source_revision(root) is None


def test_provenance_names_commit_dirty_python_packages_and_machine(tmp_path: Path) -> None:
    import platform

    from dsip_ros.provenance import provenance

    root = _repo(tmp_path)
    (root / "a.txt").write_text("two\n")
    prov = provenance(root)
    commit = _git(root, "rev-parse", "--short", "HEAD")
    assert (prov["commit"], prov["dirty"], prov["source_revision"]) == (commit, True, commit + "+dirty")
    assert prov["python"] == platform.python_version()
    assert prov["packages"]["numpy"] and "torch" in prov["packages"]
    assert prov["machine"]["cpus"] >= 1 and prov["machine"]["hostname"] == platform.node()
