"""``dsip movements RUN_DIR [RUN_DIR ...] [--json]``: arrivals and delays per movement, side by side.

Reads each run's ``sumo/tripinfo.xml`` (``sim_bridge.tripinfo``) and prints one markdown table with
a row per movement (depart edge -> arrival edge) and, per run, the arrived vehicles, their mean
time loss and their mean depart delay; then the vehicles not arrived, per depart edge. Give a DSIP
row and the fixed-time row of the same setting to see which movements the difference comes from.
Per run it also gives SUMO's ``waitingCount`` per vehicle over every vehicle in the file (arrived or
not), beside ``metrics.json``'s ``stops_per_vehicle`` as a cross-check.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("movements", help="arrivals and delays per movement of one or more runs")
    p.add_argument("runs", nargs="+", metavar="RUN_DIR",
                   help="a run's output folder (with sumo/tripinfo.xml), or a tripinfo file")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.set_defaults(func=run_movements)


def _tripinfo(run: str) -> Path:
    path = Path(run)
    return path / "sumo" / "tripinfo.xml" if path.is_dir() else path


def run_movements(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from sim_bridge.tripinfo import TripinfoError, summarize_tripinfo

    summaries = []
    for run in args.runs:
        try:
            summaries.append(summarize_tripinfo(_tripinfo(run)))
        except TripinfoError as exc:
            raise CliError(str(exc)) from exc
    labels = [Path(r).name if Path(r).is_dir() else str(r) for r in args.runs]
    if len(set(labels)) < len(labels):
        labels = [str(r) for r in args.runs]        # two runs of the same name: show the paths
    if args.json:
        print(json.dumps({"runs": [
            {"run": run, "movements": [_finite(asdict(m)) for m in s.movements],
             "unfinished_by_depart_edge": s.unfinished_by_depart_edge, "vehicles": s.vehicles,
             "sumo_waiting_count_mean": _finite_or_none(s.sumo_waiting_count_mean)}
            for run, s in zip(args.runs, summaries, strict=True)]}, indent=2))
        return 0
    names = sorted({m.movement for s in summaries for m in s.movements})
    head = ["movement"]
    for label in labels:
        head += [f"{label} arrived", "time loss s", "depart delay s"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    tables = [s.by_movement() for s in summaries]
    for name in [*names, "all"]:
        cells = [name]
        for s, table in zip(summaries, tables, strict=True):
            rows = s.movements if name == "all" else [table[name]] if name in table else []
            n = sum(m.arrived for m in rows)
            if n == 0:
                cells += ["0", "-", "-"]
                continue
            loss = sum(m.mean_time_loss_s * m.arrived for m in rows) / n
            delay = sum(m.mean_depart_delay_s * m.arrived for m in rows) / n
            cells += [str(n), f"{loss:.1f}", f"{delay:.1f}"]
        print("| " + " | ".join(cells) + " |")
    for label, s in zip(labels, summaries, strict=True):
        left = ", ".join(f"{edge} {n}" for edge, n in s.unfinished_by_depart_edge.items()) or "none"
        print(f"\n{label}: not arrived by the end, per depart edge: {left}")
        count = s.sumo_waiting_count_mean
        print(f"{label}: SUMO waitingCount per vehicle, over the {s.vehicles} in the file: "
              f"{f'{count:.2f}' if math.isfinite(count) else '- (not in the file)'}")
    return 0


def _finite_or_none(value):
    return None if isinstance(value, float) and not math.isfinite(value) else value


def _finite(d: dict) -> dict:
    """JSON has no NaN: a figure the file lacks is null."""
    return {k: _finite_or_none(v) for k, v in d.items()}
