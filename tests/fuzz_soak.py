"""Soak of the bad-input boundaries: many more inputs than the tests' fixed budget.

    python -m tests.fuzz_soak [--n 10000] [--seed 0] [--only wire,bridge,planner,bag]

Runs each boundary's strategy and check (the same ones as ``tests/*/test_*_fuzz.py``) on ``--n``
inputs and prints per boundary: the inputs, the outcomes by reason (a decoded message, a typed
error, a counted rejection or exclusion), the crashes (anything else escaping, or a contract
assertion failing: must be 0) and the longest time one input took. Exit status 1 on any crash.
Opt-in: not part of ``make test`` (10,000 inputs per boundary take minutes).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from tests.helpers.fuzz import soak

# name -> (test module, check function, what is fed)
BOUNDARIES = {
    "wire": ("tests.dsip_ros.test_wire_fuzz", "check_wire",
             "dsip_ros.wire decoders: states, commands, plans (random, cut, flipped, huge lengths)"),
    "bridge": ("tests.sim_bridge.test_command_fuzz", "check_bridge",
               "bridge command path: bytes -> StepTracker -> SumoSession.apply_command"),
    "planner": ("tests.planner_node.intake.test_confirmation_fuzz", "check_confirmation",
                "planner intake: confirmation.confirm on the crossing map"),
    "bag": ("tests.bag.test_bag_fuzz", "check_bag",
            "bag reader and recover() on damaged MCAP files and metadata.yaml"),
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tests.fuzz_soak", description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=10_000, help="inputs per boundary (default 10000)")
    parser.add_argument("--seed", type=int, default=0, help="hypothesis seed (default 0)")
    parser.add_argument("--only", default=",".join(BOUNDARIES),
                        help=f"comma-separated boundaries (default all: {','.join(BOUNDARIES)})")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.only.split(",") if n.strip()]
    unknown = [n for n in names if n not in BOUNDARIES]
    if unknown:
        parser.error(f"unknown boundaries {unknown}; choose from {list(BOUNDARIES)}")
    # the rejections are logged as warnings by design (the session, the tracker): counted here instead
    logging.disable(logging.WARNING)
    crashes = 0
    for name in names:
        module_name, check_name, what = BOUNDARIES[name]
        module = importlib.import_module(module_name)
        if hasattr(module, "warm_up"):
            module.warm_up()
        print(f"[{name}] {what}", flush=True)
        result = soak(name, module.STRATEGY, getattr(module, check_name), args.n, seed=args.seed)
        print("\n".join(result.lines()), flush=True)
        crashes += len(result.crashes)
    print(f"total crashes: {crashes}")
    return 1 if crashes else 0


if __name__ == "__main__":
    sys.exit(main())
