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


# the packages whose versions decide what a run computes (distribution names)
KEY_PACKAGES = ("dsip-ros", "numpy", "torch", "numba", "libsumo", "eclipse-sumo", "ros-jazzy-rclpy",
                "ros-jazzy-rmw-fastrtps-cpp")


def package_versions(names: tuple[str, ...] = KEY_PACKAGES) -> dict[str, str | None]:
    """Installed version of each distribution (``None`` where it is not installed); read from the
    package metadata, nothing is imported."""
    from importlib import metadata

    versions: dict[str, str | None] = {}
    for name in names:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return versions


def _cpu_model() -> str | None:
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return None


def machine() -> dict[str, object]:
    """The machine a run ran on: host name, OS, architecture, CPU model and count."""
    import os
    import platform

    return {"hostname": platform.node(), "platform": platform.platform(), "arch": platform.machine(),
            "cpu_model": _cpu_model(), "cpus": os.cpu_count()}


def provenance(root: Path = PACKAGE_ROOT) -> dict[str, object]:
    """What a run came from and ran on: the commit (``None`` outside a checkout), whether the tree
    was dirty, the full ``source_revision``, the Python version, the key packages' versions and
    the machine. ``run_config.json`` records it; results tables carry it per row."""
    import platform

    revision = source_revision(root)
    return {
        "commit": revision.removesuffix("+dirty") if revision else None,
        "dirty": revision.endswith("+dirty") if revision else None,
        "source_revision": revision,
        "python": platform.python_version(),
        "packages": package_versions(),
        "machine": machine(),
    }
