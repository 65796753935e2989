"""``dsip snapshot BAG --time T``: a PNG of the intersection at simulation time T of a bag."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from dsip_ros.cli import CliError


def _radius(text: str) -> float:
    value = float(text)
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number of metres, got {text}")
    return value


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "snapshot", help="draw a bag's intersection at one time as a PNG")
    p.add_argument("bag", type=Path, help="bag directory or .mcap file (recorded by dsip run --record)")
    p.add_argument("--time", type=float, required=True, metavar="T",
                   help="simulation time in seconds: the last vehicle states at or before it are drawn")
    p.add_argument("--out", type=Path, default=None, metavar="PNG",
                   help="image to write (default: snapshot-<T>s.png beside the bag)")
    p.add_argument("--radius", type=_radius, default=None, metavar="M",
                   help="show a square of half-side M metres around the junction (default: the whole map)")
    p.add_argument("--no-zones", action="store_true", help="leave the conflict zones out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dsip_ros.bag.errors import BagError
    from dsip_ros.live import scene as sc
    from dsip_ros.live import snapshot

    out = args.out or args.bag.resolve().parent / f"snapshot-{args.time:g}s.png"
    if out.suffix.lower() != ".png":
        raise CliError(f"--out must name a .png file, got {out}")
    try:
        scene = snapshot.scene_at(args.bag, args.time, sc.SceneSettings(zones=not args.no_zones))
    except (BagError, snapshot.SnapshotError, sc.SceneError) as exc:
        raise CliError(str(exc)) from exc
    snapshot.draw(scene, out, radius_m=args.radius)
    f = scene.frame
    counts = ", ".join(f"{n} {d}" for d, n in f.counts.items() if n)
    if f.plan_id is not None:
        plan = f"plan {f.plan_id}"
    else:
        plan = "no plan yet" if scene.has_plans else "no plans in the bag"
    print(f"t = {f.time_s:.1f} s (step {f.step}): {len(f.vehicles)} vehicles ({counts or 'none'}), {plan}")
    print(f"snapshot: {out}")
    return 0
