"""``dsip bench live``: what the live view costs a deployment.

The same short deployment (default 4-lane MedD, dsip, lockstep, 30 simulated s) runs with and
without ``--live``, alternating which goes first in each repeat so that drifting load on the
machine is shared. With ``--live`` a WebSocket client subscribed to every channel (as the Foxglove
app is) receives the scene for the whole run, so the frames are built, encoded and sent. Reported:
the bridge's wall time of the run (``metrics.json``'s ``wall_time_s``, its stepping loop) as the
median over repeats of each, their ratio against the target, the CPU time of all the run's
processes (less sensitive to the machine's other load) and of the live-view node alone, and the
frames the client received per wall-clock second.
"""

from __future__ import annotations

import argparse
import json
import re
import resource
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from dsip_ros.config import DENSITIES, LAYOUTS

TARGET_RATIO = 1.10
LIVE_DONE = re.compile(r"LIVE VIEW DONE .*cpu_s=([0-9.]+)")     # dsip_ros.live.node's last line
CLIENT_CONNECT_TIMEOUT_S = 300.0     # the client keeps trying until the deployment's live view is up


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    p = bench_subparsers.add_parser("live", help="wall-time cost of `dsip run --live` with a viewer")
    p.add_argument("--layout", type=int, choices=sorted(LAYOUTS), default=4, help="two-way lanes")
    p.add_argument("--density", choices=DENSITIES, default="MedD", help="demand of Table I")
    p.add_argument("--controller", default="dsip", choices=("dsip", "fixed-time"),
                   help="controller of the runs")
    p.add_argument("--duration", type=float, default=30.0, metavar="S", help="simulated seconds per run")
    p.add_argument("--repeats", type=int, default=3, metavar="N", help="runs with and without --live each")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep the runs' outputs under DIR")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _one(args: argparse.Namespace, out: Path, live: bool) -> dict:
    from dsip_ros.cli import CliError
    from dsip_ros.live import server
    from dsip_ros.live.client import LiveClient

    argv = [sys.executable, "-c", "import sys; from dsip_ros.cli import main; sys.exit(main())", "run",
            "--layout", str(args.layout), "--density", args.density, "--controller", args.controller,
            "--duration", str(args.duration), "--out", str(out), "--no-progress"]
    client = None
    if live:
        port = _free_port()
        argv += ["--live", "--live-port", str(port)]
        client = LiveClient(f"ws://127.0.0.1:{port}", keep_last=False,
                            connect_timeout_s=CLIENT_CONNECT_TIMEOUT_S).start(wait=False)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.monotonic()
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, check=False)
    finally:
        if client is not None:
            client.stop()
    process_wall_s = time.monotonic() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    # CPU of `dsip run` and every process it reaped: what the run asked of the machine, which the
    # machine's other load does not change much (unlike the wall time)
    cpu_s = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    if proc.returncode != 0:
        raise CliError(f"`dsip run{' --live' if live else ''}` failed ({proc.returncode}): "
                       f"{proc.stderr.strip()[-800:]}")
    metrics = json.loads((out / "metrics.json").read_text())
    row = {"live": live, "wall_time_s": metrics["wall_time_s"], "process_wall_s": process_wall_s,
           "cpu_s": cpu_s, "vehicles_active_at_end": metrics["vehicles_active_at_end"],
           "planner_p50_ms": metrics.get("planner", {}).get("planner_latency_ms", {}).get("p50")}
    if client is not None:
        if not client.connected:
            raise CliError(f"the bench's client never reached the live view of {out} "
                           f"(see {out}/logs/live.log)")
        frames = client.count(server.VEHICLES_TOPIC)
        row["frames_received"] = frames
        row["frames_per_s"] = frames / metrics["wall_time_s"] if metrics["wall_time_s"] > 0 else 0.0
        row["mb_received"] = client.received.bytes_total / 1e6
        done = LIVE_DONE.search((out / "logs" / "live.log").read_text())
        row["live_cpu_s"] = float(done.group(1)) if done else float("nan")
    return row


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError

    if args.repeats < 1:
        raise CliError(f"--repeats must be >= 1, got {args.repeats}")
    if not args.duration > 0:
        raise CliError(f"--duration must be > 0, got {args.duration}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="dsip_bench_live_") as tmp:
        base = args.keep or Path(tmp)
        for i in range(args.repeats):
            order = (False, True) if i % 2 == 0 else (True, False)
            for live in order:
                rows.append(_one(args, base / f"{'live' if live else 'plain'}_{i}", live))
                print(f"repeat {i + 1}/{args.repeats} {'with' if live else 'without'} --live: "
                      f"{rows[-1]['wall_time_s']:.1f} s", file=sys.stderr, flush=True)
    plain = [r for r in rows if not r["live"]]
    live = [r for r in rows if r["live"]]
    med = statistics.median
    summary = {
        "setting": f"{args.layout}:{args.density}:{args.controller}", "duration_s": args.duration,
        "repeats": args.repeats,
        "wall_time_s_plain": med(r["wall_time_s"] for r in plain),
        "wall_time_s_live": med(r["wall_time_s"] for r in live),
        "wall_time_s_all": [(r["live"], round(r["wall_time_s"], 2)) for r in rows],
        "cpu_s_plain": med(r["cpu_s"] for r in plain),
        "cpu_s_live": med(r["cpu_s"] for r in live),
        "live_node_cpu_s": med(r["live_cpu_s"] for r in live),
        "planner_p50_ms": [(r["live"], round(r["planner_p50_ms"] or 0.0, 1)) for r in rows],
        "frames_per_s_live": med(r["frames_per_s"] for r in live),
        "frames_received": [r["frames_received"] for r in live],
        "mb_received": [round(r["mb_received"], 1) for r in live],
        "vehicles_active_at_end": [r["vehicles_active_at_end"] for r in rows],
    }
    summary["ratio"] = summary["wall_time_s_live"] / summary["wall_time_s_plain"]
    summary["cpu_ratio"] = summary["cpu_s_live"] / summary["cpu_s_plain"]
    summary["target_ratio"] = TARGET_RATIO
    summary["meets_target"] = summary["ratio"] <= TARGET_RATIO
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for key, value in summary.items():
            print(f"{key:<24} {value:.3f}" if isinstance(value, float) else f"{key:<24} {value}")
    return 0
