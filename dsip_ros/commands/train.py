"""``dsip train``: train the trajectory diffusion prior and write the checkpoint + loss curve.

The defaults reproduce the shipped ``planner_node/models/prior.pt`` (seed 0) on 2 CPU cores; CUDA
is used when present (``--device auto``).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("train", help="train the trajectory diffusion prior (writes prior.pt)")
    p.add_argument("--out", type=Path, default=None,
                   help="checkpoint path (default: the shipped planner_node/models/prior.pt)")
    p.add_argument("--loss-png", type=Path, default=None,
                   help="loss curve PNG (default: <out dir>/prior_loss.png)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=None, help="training steps (default 20000)")
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--samples", type=int, default=None, help="generated training trajectories")
    p.add_argument("--width", type=int, default=None)
    p.add_argument("--depth", type=int, default=None)
    p.add_argument("--threads", type=int, default=1,
                   help="torch CPU threads (1 is fastest on a shared 2-core box)")
    p.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from dsip_ros.cli import CliError
    from planner_node.prior.checkpoint import default_checkpoint_path
    from planner_node.prior.train import TrainConfig, train_and_save

    if args.out is None:
        args.out = default_checkpoint_path()

    overrides = {k: v for k, v in {
        "steps": args.steps, "batch_size": args.batch_size, "n_samples": args.samples,
        "width": args.width, "depth": args.depth,
    }.items() if v is not None}
    try:
        config = replace(TrainConfig(seed=args.seed, threads=args.threads, device=args.device), **overrides)
    except ValueError as exc:
        raise CliError(f"bad training option: {exc}") from exc
    loss_png = args.loss_png or args.out.parent / "prior_loss.png"
    try:
        result = train_and_save(config, args.out, loss_png)
    except ValueError as exc:
        raise CliError(str(exc)) from exc
    print(f"wrote {args.out} ({args.out.stat().st_size / 1e6:.2f} MB) and {loss_png}; "
          f"final loss {result.prior.train_info['final_loss_mean_last_500']:.4f}, {result.wall_s:.0f} s "
          f"on {result.prior.train_info['device']}")
    return 0
