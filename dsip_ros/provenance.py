"""Which source a run came from: the git commit of the checkout the package runs from.

A row of ``dsip experiments`` is only comparable with another when both came from the same
planner; ``run_config.json`` records the commit so that a table built from old and new rows can
say which is which. Outside a git checkout (an installed wheel) or without git, there is no
commit to record, and ``source_revision`` says so with ``None`` rather than guessing.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent.parent
GIT_TIMEOUT_S = 5.0


def _git(root: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(("git", "-C", str(root), *args), capture_output=True, text=True,
                              timeout=GIT_TIMEOUT_S, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def source_revision(root: Path = PACKAGE_ROOT) -> str | None:
    """Short commit of the checkout at ``root``, with ``+dirty`` when tracked files differ from it
    (what ran is then not exactly that commit); ``None`` when ``root`` is not in a git checkout."""
    commit = _git(root, "rev-parse", "--short", "HEAD")
    if not commit:
        return None
    status = _git(root, "status", "--porcelain", "--untracked-files=no")
    return f"{commit}+dirty" if status else commit
