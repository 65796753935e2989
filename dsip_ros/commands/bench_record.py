"""``dsip bench record``: what recording costs a `dsip run`, and whether it drops anything.

Runs the same scenario (default: 8 lanes, MaxD, fixed-time, lockstep) with and without
``--record``, interleaved, ``--repeats`` times each, through the real processes. Reports the
median stepping wall time (the bridge's ``wall_time_s``) and whole-process wall time of both, the
overhead in percent, the recorded message counts against what the bridge published (one
VehicleStateArray and one /clock per step, one VehicleCommandArray per executor host per step), and
the bag size in MB per simulated minute.
"""

from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dsip_ros.commands.run import add_demand_arguments


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    p = bench_subparsers.add_parser("record", help="recorder overhead and drops during `dsip run`")
    p.add_argument("--layout", default="8", choices=("4", "6", "8"), help="two-way lanes")
    p.add_argument("--density", default="MaxD", help="demand of Table I")
    add_demand_arguments(p)
    p.add_argument("--controller", default="fixed-time", help="controller of the runs")
    p.add_argument("--duration", type=float, default=120.0, metavar="S", help="simulated s per run")
    p.add_argument("--repeats", type=int, default=3, help="runs with and without recording each")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep run outputs under DIR")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def _one(args: argparse.Namespace, out: Path, record: bool) -> dict:
    from dsip_ros.cli import CliError

    argv = [sys.executable, "-c", "import sys; from dsip_ros.cli import main; sys.exit(main())", "run",
            "--layout", args.layout, "--density", args.density, "--controller", args.controller,
            "--demand-scale", repr(args.demand_scale), "--demand-reading", args.demand_reading,
            "--duration", str(args.duration), "--out", str(out), "--no-progress"]
    if record:
        argv.append("--record")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True, check=False)
    total_s = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # CPU of `dsip run` and every process it reaped (bridge, hosts, recorder): less sensitive to
    # other load on the machine than wall time
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise CliError(f"`dsip run` failed ({proc.returncode}): {proc.stderr.strip()[-800:]}")
    metrics = json.loads((out / "metrics.json").read_text())
    row = {"record": record, "wall_time_s": metrics["wall_time_s"], "process_wall_s": total_s,
           "cpu_s": cpu_s,
           "steps": metrics["lockstep"]["steps"], "executor_hosts": metrics.get("executor_hosts", 1),
           "vehicles_active_at_end": metrics["vehicles_active_at_end"]}
    if record:
        from dsip_ros import topics
        from dsip_ros.bag.reader import BagReader

        with BagReader(out / "bag") as reader:
            counts = {s.topic.name: s.message_count for s in reader.topics}
            size = sum(p.stat().st_size for p in reader.file_paths)
        steps, hosts = row["steps"], row["executor_hosts"]
        row["published"] = {topics.VEHICLE_STATES: steps, topics.CLOCK: steps, topics.COMMANDS: steps * hosts}
        row["recorded"] = {t: counts.get(t, 0) for t in row["published"]}
        done = [line for line in (out / "logs" / "recorder.log").read_text().splitlines()
                if line.startswith("RECORDER DONE")] if (out / "logs" / "recorder.log").exists() else []
        row["recorder_done"] = done[-1] if done else ""
        row["bag_mb"] = size / 1e6
        row["mb_per_sim_minute"] = size / 1e6 / (args.duration / 60.0)
    return row


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from dsip_ros.commands.run import demand_scales_from_args
    from dsip_ros.config import demand_suffix

    if args.repeats < 1:
        raise CliError(f"--repeats must be >= 1, got {args.repeats}")
    demand_scales_from_args(args)     # refused here, not by the first `dsip run`
    rows = []
    with tempfile.TemporaryDirectory(prefix="dsip_bench_record_") as tmp:
        base = args.keep or Path(tmp)
        for i in range(args.repeats):
            for record in (False, True):
                rows.append(_one(args, base / f"{'rec' if record else 'plain'}_{i}", record))
    plain = [r for r in rows if not r["record"]]
    rec = [r for r in rows if r["record"]]
    med = statistics.median
    summary = {
        "setting": f"{args.layout}:{args.density}{demand_suffix(args.demand_scale, args.demand_reading)}"
                   f":{args.controller}", "duration_s": args.duration,
        "demand_scale": args.demand_scale, "demand_reading": args.demand_reading,
        "repeats": args.repeats,
        "wall_time_s_plain": med(r["wall_time_s"] for r in plain),
        "wall_time_s_record": med(r["wall_time_s"] for r in rec),
        "process_wall_s_plain": med(r["process_wall_s"] for r in plain),
        "process_wall_s_record": med(r["process_wall_s"] for r in rec),
        "cpu_s_plain": med(r["cpu_s"] for r in plain),
        "cpu_s_record": med(r["cpu_s"] for r in rec),
        "wall_time_s_all": [(r["record"], round(r["wall_time_s"], 2)) for r in rows],
        "recorder_done": [r["recorder_done"] for r in rec],
        "dropped": sum(max(0, p - r["recorded"][t]) for r in rec for t, p in r["published"].items()),
        "published_vs_recorded": [(r["published"], r["recorded"]) for r in rec],
        "mb_per_sim_minute": med(r["mb_per_sim_minute"] for r in rec),
        "vehicles_active_at_end": [r["vehicles_active_at_end"] for r in rec],
    }
    summary["overhead_pct"] = 100.0 * (summary["wall_time_s_record"] / summary["wall_time_s_plain"] - 1.0)
    summary["cpu_overhead_pct"] = 100.0 * (summary["cpu_s_record"] / summary["cpu_s_plain"] - 1.0)
    summary["process_overhead_pct"] = 100.0 * (
        summary["process_wall_s_record"] / summary["process_wall_s_plain"] - 1.0)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for key, value in summary.items():
            print(f"{key:<24} {value:.3f}" if isinstance(value, float) else f"{key:<24} {value}")
    return 0
