"""``dsip closed-loop``: one DSIP run in a single process, without ROS, for quick experiments.

SUMO (libsumo) -> planner every 4 steps -> executor -> SUMO, in lockstep (``planner_node.closed_loop``):
the same pure pieces ``dsip run --controller dsip`` wires over DDS, without the processes. Planner
settings are given as ``--param NAME=VALUE`` (the ``PlannerConfig`` fields, as the node's ROS
parameters). It prints the run's metrics, the vehicles past the junction every 10 simulated
seconds, and a summary of the planner's reports. ``--out DIR`` also keeps the run: SUMO's
``DIR/sumo/tripinfo.xml`` (so ``dsip movements DIR`` reads it) and the printed summary as
``DIR/closed_loop.json``; an existing, non-empty DIR is refused, never overwritten. The deliverable
rows go through ``dsip run`` (``dsip experiments``); this is for trying a setting in a minute.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
from pathlib import Path

from dsip_ros.commands.experiments import DENSITIES, LAYOUTS
from dsip_ros.commands.run import add_demand_arguments, demand_scales_from_args

METRIC_KEYS = ("vehicles_departed", "vehicles_arrived", "mean_time_loss_s", "mean_depart_delay_s",
               "mean_total_delay_s",
               "mean_speed_mps", "throughput_veh_per_h", "gap_violations", "min_gap_m", "max_decel_mps2",
               "abrupt_decelerations", "stops_per_vehicle", "never_stopped_share", "stopped_vehicles",
               "sumo_collisions", "sumo_emergency_braking_warnings")


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("closed-loop",
                              help="one DSIP run in one process, without ROS")
    p.add_argument("--layout", type=int, choices=LAYOUTS, default=4, help="two-way lanes: 4, 6 or 8")
    p.add_argument("--density", choices=DENSITIES, default="MedD", help="demand of Table I")
    add_demand_arguments(p)
    p.add_argument("--duration", type=float, default=60.0, metavar="S", help="simulated seconds (default 60)")
    p.add_argument("--seed", type=int, default=0, help="seed of the departures and of SUMO")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="planner setting (repeatable), e.g. use_cbs=false, window_policy=fcfs")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="keep the run in DIR (new or empty): sumo/tripinfo.xml and closed_loop.json")
    p.set_defaults(func=run_closed_loop_verb)


def planner_config(params: list[str]):
    """``PlannerConfig`` with ``NAME=VALUE`` settings, each converted to its field's type."""
    from dsip_ros.cli import CliError
    from planner_node.config import PlannerConfig

    fields = {f.name: f for f in dataclasses.fields(PlannerConfig)}
    changes: dict[str, object] = {}
    for item in params:
        name, sep, text = item.partition("=")
        if not sep or name not in fields:
            raise CliError(f"--param {item!r}: expected NAME=VALUE with NAME one of the planner settings "
                           f"(planner_node/config.py), e.g. use_cbs=false")
        kind = type(fields[name].default)
        if kind is bool:
            if text.lower() not in ("true", "false", "1", "0"):
                raise CliError(f"--param {name}: {text!r} is not a boolean (true or false)")
            changes[name] = text.lower() in ("true", "1")
        else:
            try:
                changes[name] = kind(text)
            except ValueError as exc:
                raise CliError(f"--param {name}: {text!r} is not a {kind.__name__}") from exc
    try:
        return PlannerConfig(**changes)
    except ValueError as exc:
        raise CliError(f"invalid planner settings: {exc}") from exc


def past_junction(snapshots) -> list[tuple[float, int]]:
    """(time, vehicles seen past the junction so far) every 10 simulated seconds: a vehicle counts once
    it is on a normal lane of its route after the first (``route_index`` >= 1)."""
    seen: set[str] = set()
    out = []
    for snap in snapshots:
        seen.update(v.id for v in snap.vehicles if v.route_index >= 1 and not v.lane_id.startswith(":"))
        if snap.step > 0 and round(snap.time_s, 3) % 10 == 0:
            out.append((round(snap.time_s), len(seen)))
    return out


def run_closed_loop_verb(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from planner_node.closed_loop import run_closed_loop
    from planner_node.query import Planner
    from planner_node.report import PlannerStats
    from sim_bridge.scenario import ScenarioSpec, generate_scenario

    if not args.duration > 0:
        raise CliError(f"--duration must be positive, got {args.duration}")
    (demand_scale,) = demand_scales_from_args(args)
    out_dir = args.out
    if out_dir is not None and out_dir.exists() and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise CliError(f"--out {out_dir}: already exists and is not an empty folder; "
                       f"give a new one (runs are never overwritten)")
    cfg = planner_config(args.param)
    try:
        planner = Planner(cfg)
    except (ValueError, RuntimeError, OSError) as exc:
        raise CliError(f"cannot build the planner: {exc}") from exc
    spec = ScenarioSpec.from_layout(args.layout, density=args.density, seed=args.seed, controller="dsip",
                                    duration_s=args.duration, demand_scale=demand_scale,
                                    demand_scaling=args.demand_reading)
    result = run_closed_loop(generate_scenario(spec), planner, args.duration,
                             keep_snapshots_every=10,
                             output_dir=None if out_dir is None else out_dir / "sumo")
    reports = result.reports
    planned = sum(r.vehicles_planned for r in reports)
    stats = PlannerStats()
    for r in reports:
        stats.add(r)
    summary = stats.to_json_dict(cfg)
    out = {
        "layout": args.layout, "density": args.density, "demand_scale": demand_scale,
        "demand_reading": args.demand_reading, "seed": args.seed, "duration_s": args.duration,
        "params": args.param,
        "metrics": {k: result.metrics.get(k) for k in METRIC_KEYS},
        "past_junction": past_junction(result.snapshots),
        "planner": {
            "queries": len(reports),
            "fallback_share": (sum(r.fallbacks for r in reports) / planned) if planned else None,
            "unresolved": summary["unresolved_vehicles"],
            "verified_conflicts": summary["verified_conflicts_executed"],
            "latency_ms_p50": statistics.median(r.latency_ms for r in reports) if reports else None,
            "release_holds": summary["release_holds"],
            "close_releases": summary["close_releases"],
        },
        "wall_s": round(result.wall_s, 1),
    }
    text = json.dumps(out, indent=2)
    if out_dir is not None:
        (out_dir / "closed_loop.json").write_text(text + "\n")
    print(text)
    return 0
