"""``dsip bench campaign``: the same small grid run with one worker and with two, timed.

Each pass is a fresh ``dsip experiments`` engine (a local Ray instance of N CPUs, every row a real
``dsip run``) into its own temporary directory, rows forced. The figure is the wall time from
the first row submitted to the last finished (Ray's start and shutdown are reported beside it),
and the ratio is two workers' over one's (target: at most 0.6). Fixed-time rows by default: they
do not depend on the machine's speed, so both passes run the same rows.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

TARGET_RATIO = 0.6


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    p = bench_subparsers.add_parser("campaign", help="speed-up of a small campaign with 1 and 2 workers")
    p.add_argument("--layouts", type=int, nargs="+", default=[4], metavar="L", help="layouts of the rows")
    p.add_argument("--densities", nargs="+", default=["MinD"], metavar="D", help="densities of the rows")
    p.add_argument("--controllers", nargs="+", default=["fixed-time"], metavar="NAME",
                   help="controllers of the rows")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3], metavar="S",
                   help="seeds of the rows")
    p.add_argument("--duration", type=float, default=60.0, metavar="S", help="simulated s per row")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2], metavar="N",
                   help="the passes (default 1 2); the ratio is the last over the first")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the rows under DIR")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from dsip_ros.campaign import engine
    from dsip_ros.campaign.spec import Campaign, CampaignError
    from dsip_ros.cli import CliError
    from dsip_ros.provenance import machine, source_revision

    try:
        c = Campaign(layouts=tuple(args.layouts), densities=tuple(args.densities),
                     controllers=tuple(args.controllers), seeds=tuple(args.seeds),
                     duration_s=args.duration, source="flags")
    except CampaignError as exc:
        raise CliError(str(exc)) from exc
    rows = c.rows()
    passes = []
    with tempfile.TemporaryDirectory(prefix="dsip-bench-campaign-") as tmp:
        root = args.keep or Path(tmp)
        for workers in args.workers:
            out = root / f"workers-{workers}"
            tasks = [engine.RowTask.of(r, out, lockstep_timeout_s=30.0) for r in rows]
            t0 = time.monotonic()
            outcome = engine.Engine(engine.RayBackend(workers=workers),
                                    progress=engine.Progress(enabled=False)).run(tasks, force=True)
            total = time.monotonic() - t0
            if outcome.failed or outcome.interrupted:
                raise CliError(f"{len(outcome.failed)} rows failed with {workers} worker(s):\n"
                               + engine.failure_report(outcome.failed, out))
            walls = [r.wall_s for r in outcome.finished]
            passes.append({"workers": workers, "rows": len(rows), "rows_wall_s": round(outcome.wall_s, 1),
                           "with_ray_start_s": round(total, 1),
                           "mean_row_s": round(sum(walls) / len(walls), 1)})
    ratio = passes[-1]["rows_wall_s"] / passes[0]["rows_wall_s"]
    result = {"grid": [r.name for r in rows], "passes": passes, "ratio": round(ratio, 3),
              "target_ratio": TARGET_RATIO, "met": ratio <= TARGET_RATIO,
              "source_revision": source_revision(), "machine": machine()}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{len(rows)} rows ({', '.join(args.controllers)}, {args.duration:g} s each)")
    print("| workers | rows wall s | with Ray start/stop s | mean row s |")
    print("|---|---|---|---|")
    for p in passes:
        print(f"| {p['workers']} | {p['rows_wall_s']:.1f} | {p['with_ray_start_s']:.1f} | "
              f"{p['mean_row_s']:.1f} |")
    print(f"ratio {passes[-1]['workers']} workers / {passes[0]['workers']}: {ratio:.2f} "
          f"(target <= {TARGET_RATIO}: {'met' if ratio <= TARGET_RATIO else 'NOT met'})")
    return 0
