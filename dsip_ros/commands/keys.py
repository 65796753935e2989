"""``dsip keys OUT_DIR``: generate the planner's plan-signing key pair (``dsip_ros.signing``)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "keys", help="make the Ed25519 key pair that signs the plans")
    p.add_argument("out_dir", type=Path, metavar="OUT_DIR",
                   help="folder for plan_signing_key.pem (mode 0600) and plan_verify_key.pem; "
                        "existing key files are never overwritten")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from dsip_ros.signing import KeyFileError, generate_key_pair

    try:
        private_path, public_path = generate_key_pair(args.out_dir)
    except KeyFileError as exc:
        raise CliError(str(exc)) from exc
    print(f"signing key (planner, keep private): {private_path}")
    print(f"verify key (executors): {public_path}")
    return 0
