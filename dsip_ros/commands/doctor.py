"""``dsip doctor``: check that ROS 2, the dsip messages, SUMO and torch are usable here."""

from __future__ import annotations

import argparse
import importlib


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("doctor", help="check the installation (ROS 2, msgs, SUMO, torch)")
    p.set_defaults(func=run)


CHECKS = (
    ("rclpy", "rclpy", "make setup (installs the ros-jazzy-* wheels)"),
    ("dsip_msgs", "dsip_msgs.msg", "make msgs (builds msgs/dsip_msgs into .venv)"),
    ("libsumo", "libsumo", "make setup (installs libsumo)"),
    ("torch", "torch", "make setup (installs torch==2.13.0, CPU)"),
    ("mcap", "mcap", "make setup"),
)


def run(args: argparse.Namespace) -> int:
    failed = 0
    for label, module, fix in CHECKS:
        try:
            mod = importlib.import_module(module)
            version = getattr(mod, "__version__", "")
            print(f"ok      {label} {version}".rstrip())
        except Exception as exc:  # report every failure, not just the first
            failed += 1
            print(f"MISSING {label}: {exc.__class__.__name__}: {exc} -> fix: {fix}")
    return 1 if failed else 0
