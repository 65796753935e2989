"""Build the ``msgs/`` ROS interface packages into the virtual environment.

Run as ``python -m dsip_ros.build_msgs`` with the venv's interpreter (``make`` does this).
It uses only the standard library so that it can run before anything else works.

Steps, each idempotent:
1. Rewrite the two build-container paths that the ROS wheels' exported CMake targets carry
   (``/opt/python/cp311-cp311/include/python3.11`` and its numpy include dir) to this
   interpreter's include dir and ``numpy.get_include()`` (pitfall 2 of the wheels note).
2. Configure, build and install every package under ``msgs/`` with CMake into ``sys.prefix``
   (the venv), so its libraries land in ``.venv/lib`` where the wheels' bootstrapper already puts
   ``LD_LIBRARY_PATH``, and its Python package in site-packages.
3. Install ``dsip_ament_prefix.pth`` so that every interpreter of the venv has the venv on
   ``AMENT_PREFIX_PATH`` (type-support lookup of custom packages needs it) without anyone
   setting environment variables by hand.

A stamp file keyed by the hash of the package sources skips the build when nothing changed.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
MSGS_DIR = ROOT / "msgs"
BUILD_DIR = ROOT / "build" / "msgs"
CONTAINER_PY_INCLUDE = "/opt/python/cp311-cp311/include/python3.11"
CONTAINER_NUMPY_INCLUDE = "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include"
PTH_NAME = "dsip_ament_prefix.pth"


class BuildError(RuntimeError):
    """The interface packages could not be built; the message says what to install or fix."""


def _require_tools() -> None:
    missing = [tool for tool in ("cmake", "make") if shutil.which(tool) is None]
    if shutil.which("cc") is None and shutil.which("gcc") is None:
        missing.append("a C compiler (cc/gcc)")
    if shutil.which("c++") is None and shutil.which("g++") is None:
        missing.append("a C++ compiler (c++/g++)")
    if missing:
        raise BuildError(
            "missing build tools: " + ", ".join(missing)
            + ". Install them, e.g. `sudo apt-get install cmake make gcc g++`, then rerun `make test`."
        )


def patch_exported_cmake(prefix: Path) -> int:
    """Point the wheels' exported CMake targets at this machine's include dirs. Returns files changed."""
    import numpy  # installed by the venv's requirements before this runs

    replacements = {
        CONTAINER_NUMPY_INCLUDE: numpy.get_include(),
        CONTAINER_PY_INCLUDE: sysconfig.get_path("include"),
    }
    changed = 0
    for path in (prefix / "share").glob("*/cmake/*Export.cmake"):
        text = path.read_text()
        new = text
        for old, repl in replacements.items():  # numpy first: it contains the python prefix
            new = new.replace(old, repl)
        if new != text:
            path.write_text(new)
            changed += 1
    return changed


def _source_hash(packages: list[Path]) -> str:
    digest = hashlib.sha256()
    digest.update(sys.prefix.encode())
    for pkg in packages:
        for path in sorted(p for p in pkg.rglob("*") if p.is_file()):
            digest.update(str(path.relative_to(MSGS_DIR)).encode())
            digest.update(path.read_bytes())
    return digest.hexdigest()


def _run(cmd: list[str], env: dict[str, str], log: Path) -> None:
    with log.open("a") as fh:
        fh.write("$ " + " ".join(cmd) + "\n")
        fh.flush()
        result = subprocess.run(cmd, env=env, stdout=fh, stderr=subprocess.STDOUT, check=False)
    if result.returncode != 0:
        tail = "\n".join(log.read_text().splitlines()[-30:])
        raise BuildError(f"`{' '.join(cmd)}` failed (exit {result.returncode}); full log: {log}\n{tail}")


def build_package(pkg: Path, prefix: Path, jobs: int) -> None:
    build = BUILD_DIR / pkg.name
    build.mkdir(parents=True, exist_ok=True)
    log = build / "build.log"
    log.write_text("")
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = str(prefix)
    env["CMAKE_PREFIX_PATH"] = str(prefix)
    env["PATH"] = f"{prefix / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    _run(
        [
            "cmake", "-S", str(pkg), "-B", str(build),
            f"-DCMAKE_INSTALL_PREFIX={prefix}",
            "-DBUILD_TESTING=OFF",
            f"-DPython3_EXECUTABLE={sys.executable}",
            "-DCMAKE_BUILD_TYPE=Release",
        ],
        env, log,
    )
    _run(["cmake", "--build", str(build), "-j", str(jobs)], env, log)
    _run(["cmake", "--install", str(build)], env, log)


def install_ament_pth(prefix: Path) -> Path:
    site = Path(sysconfig.get_paths()["purelib"])
    pth = site / PTH_NAME
    line = (
        "import os; p=os.environ.get('AMENT_PREFIX_PATH', ''); "
        f"os.environ['AMENT_PREFIX_PATH'] = p if {str(prefix)!r} in p.split(os.pathsep) "
        f"else os.pathsep.join(x for x in ({str(prefix)!r}, p) if x)\n"
    )
    if not pth.exists() or pth.read_text() != line:
        pth.write_text(line)
    return pth


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--force", action="store_true", help="rebuild even if sources are unchanged")
    parser.add_argument("--jobs", type=int, default=2)
    args = parser.parse_args(argv)
    if sys.prefix == sys.base_prefix:
        print("build_msgs: run this with the virtual environment's python (make does)", file=sys.stderr)
        return 2
    prefix = Path(sys.prefix)
    packages = sorted(p.parent for p in MSGS_DIR.glob("*/package.xml"))
    try:
        install_ament_pth(prefix)
        stamp = BUILD_DIR / "stamp"
        key = _source_hash(packages)
        if not args.force and stamp.exists() and stamp.read_text() == key:
            return 0
        _require_tools()
        patch_exported_cmake(prefix)
        for pkg in packages:
            print(f"build_msgs: building {pkg.name} into {prefix}", flush=True)
            build_package(pkg, prefix, args.jobs)
        stamp.write_text(key)
    except BuildError as exc:
        print(f"build_msgs: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
