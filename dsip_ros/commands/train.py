"""``dsip train [OPTIONS]``: train the speed-profile diffusion prior and write the checkpoint + loss curve.

The options are those of ``python -m planner_node.sampling.train`` (``dsip train --help`` lists
them), handed over as they are; ``--out`` defaults to the shipped
``planner_node/models/profile_prior.pt``, which the defaults reproduce (seed 0).
"""

from __future__ import annotations

import argparse


def register(subparsers: argparse._SubParsersAction) -> None:
    # the options are the training module's own: handed over unparsed (prefix '+': no '-' option
    # is this parser's), so that listing the verbs does not import torch
    p = subparsers.add_parser("train", add_help=False, prefix_chars="+",
                              help="train the speed-profile diffusion prior")
    p.add_argument("options", nargs=argparse.REMAINDER,
                   help="the training options (`dsip train --help` lists them)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from planner_node.sampling import train
    from planner_node.sampling.checkpoint import default_profile_checkpoint_path

    try:
        return train.main(args.options, prog="dsip train", default_out=default_profile_checkpoint_path())
    except ValueError as exc:
        raise CliError(f"bad training option: {exc}") from exc
