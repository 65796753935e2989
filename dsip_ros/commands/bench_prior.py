"""``dsip bench prior [OPTIONS]``: quality and latency of the speed-profile prior's sampler.

The options are those of ``python -m planner_node.sampling.bench`` (``dsip bench prior --help``
lists them), handed over as they are.
"""

from __future__ import annotations

import argparse


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    # handed over unparsed (prefix '+': no '-' option is this parser's), so that listing the
    # benchmarks does not import torch
    p = bench_subparsers.add_parser(
        "prior", add_help=False, prefix_chars="+",
        help="speed-profile prior: validity, window error, latency")
    p.add_argument("options", nargs=argparse.REMAINDER,
                   help="the benchmark's options (`dsip bench prior --help` lists them)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from planner_node.sampling import bench
    from planner_node.sampling.checkpoint import ProfileCheckpointError

    try:
        return bench.main(args.options, prog="dsip bench prior")
    except (ProfileCheckpointError, ValueError) as exc:
        raise CliError(str(exc)) from exc
