"""``dsip bench prior [--json]``: quality and latency of the trajectory prior's guided sampler."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    p = bench_subparsers.add_parser(
        "prior", help="diffusion prior: goal/lane/kinematics/disks, latency B1..512"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object (progress goes to stderr)")
    p.add_argument("--checkpoint", type=Path, default=None, help="default: the shipped prior.pt")
    p.add_argument("--n", type=int, default=256, help="queries per quality set")
    p.add_argument("--batch-sizes", default="1,8,64,128,256,350,512")
    p.add_argument("--repeats", type=int, default=10, help="timed calls per batch size (median)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads (2 threads were ~10x slower than 1 on the loaded shared box)")
    p.add_argument("--scheduler", choices=("ddim", "ddpm"), default=None)
    p.add_argument("--steps", type=int, default=None, help="denoising steps from noise")
    p.add_argument("--no-sumo", action="store_true", help="skip the SUMO layout set")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from dsip_ros.cli import CliError
    from planner_node.prior.bench import run_benchmark
    from planner_node.prior.checkpoint import CheckpointError, load_default_prior, load_prior
    from planner_node.sampling import SamplerConfig

    try:
        sizes = tuple(int(s) for s in args.batch_sizes.split(",") if s.strip())
    except ValueError as exc:
        raise CliError(f"--batch-sizes must be comma-separated integers, got {args.batch_sizes!r}") from exc
    if not sizes or min(sizes) < 1 or args.n < 1 or args.repeats < 1:
        raise CliError("--batch-sizes, --n and --repeats must be positive")
    try:
        prior = load_prior(args.checkpoint) if args.checkpoint else load_default_prior()
    except CheckpointError as exc:
        raise CliError(str(exc)) from exc
    cfg = SamplerConfig()
    try:
        if args.scheduler:
            cfg = replace(cfg, scheduler=args.scheduler)
        if args.steps:
            cfg = replace(cfg, num_steps=args.steps, warm_steps=min(cfg.warm_steps, args.steps))
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    log = (lambda s: print(s, file=sys.stderr)) if args.json else print
    result = run_benchmark(prior, n=args.n, batch_sizes=sizes, repeats=args.repeats, threads=args.threads,
                           sumo_layouts=() if args.no_sumo else (8,), config=cfg, log=log)
    if args.json:
        print(json.dumps(result))
    return 0
