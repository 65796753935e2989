"""``dsip bag info|recover|metrics BAG``: inspect, repair and evaluate recorded bags."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from dsip_ros.cli import CliError


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("bag", help="inspect, repair or evaluate a recorded bag")
    sub = p.add_subparsers(dest="bag_command", metavar="SUBCOMMAND", required=True)
    info = sub.add_parser("info", help="topics, types, counts, duration, size (like ros2 bag info)")
    info.add_argument("bag", type=Path, help="bag directory or .mcap file")
    info.set_defaults(func=run_info)
    rec = sub.add_parser("recover", help="rebuild a valid bag from a killed recording's complete chunks")
    rec.add_argument("bag", type=Path, help="bag directory or .mcap file")
    rec.set_defaults(func=run_recover)
    met = sub.add_parser("metrics", help="recompute the run's metrics from the bag's vehicle states alone")
    met.add_argument("bag", type=Path, help="bag directory or .mcap file")
    met.add_argument("--json", action="store_true", help="print the metrics as JSON")
    met.add_argument("--speed-limit", type=float, default=None, metavar="MPS",
                     help="lane speed limit for time loss (default: from the bag's custom data or 13.89)")
    met.set_defaults(func=run_metrics)


def run_info(args: argparse.Namespace) -> int:
    from dsip_ros.bag.errors import BagError
    from dsip_ros.bag.info import format_info
    from dsip_ros.bag.reader import BagReader

    try:
        with BagReader(args.bag) as reader:
            print(format_info(reader.metadata, reader.file_paths))
    except BagError as exc:
        raise CliError(str(exc)) from exc
    return 0


def run_recover(args: argparse.Namespace) -> int:
    from dsip_ros.bag.errors import BagError
    from dsip_ros.bag.recovery import recover

    try:
        report = recover(args.bag)
    except BagError as exc:
        raise CliError(str(exc)) from exc
    for f in report.files:
        if f.was_truncated:
            print(f"{f.name}: recovered {f.messages} messages from its complete chunks "
                  f"(the unfinished original is kept as {f.kept_original})")
        else:
            print(f"{f.name}: complete, kept as is ({f.messages} messages)")
    meta = report.metadata
    print(f"{report.bag}: valid bag, {meta.message_count} messages on {len(meta.topics)} topics, "
          f"{meta.duration_ns / 1e9:.3f} s")
    return 0


def run_metrics(args: argparse.Namespace) -> int:
    from dsip_ros.bag.errors import BagError
    from dsip_ros.bag.metrics import MetricsUnavailableError, metrics_from_bag

    try:
        result = metrics_from_bag(args.bag, speed_limit_mps=args.speed_limit)
    except (BagError, MetricsUnavailableError) as exc:
        raise CliError(str(exc)) from exc
    if args.json:
        json.dump(result, sys.stdout, indent=2, sort_keys=True)
        print()
    else:
        width = max(len(k) for k in result) if result else 0
        for key, value in result.items():
            print(f"{key:<{width}}  {value}")
    return 0
