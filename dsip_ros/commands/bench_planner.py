"""``dsip bench planner [--json]``: planning-query latency against the number of active vehicles.

Traffic is generated per (layout, density, demand scale): the scenario runs in SUMO (libsumo, SUMO
driving every vehicle at the unregulated junction) for ``--warmup`` simulated seconds, then the
states of every planning step (each 0.4 s) of the next ``--queries`` steps are planned one after
another by the real planner (windows booked on the conflict zones, the window-conditioned
diffusion sampler, CBS and the walk, exactly the code the node runs). Only the query is timed (wall
clock, ``time.perf_counter``), never SUMO.

``--bag BAG`` plans recorded traffic instead: the states of a ``dsip run --record`` bag (every
planning step after ``--warmup`` simulated seconds, ``--queries`` of them) with the bag's map, so the
load is what a run planned (the 8-lane rows have far more vehicles in the network than the
SUMO-driven warm-up leaves).

``--idle S`` sleeps S s before each timed query. The node waits for the next planning step's
states between its queries (in a run, while SUMO steps and the executors apply the plan). On the
2-core dev VM a query after such a pause took 15-20 % longer than one planned back to back in one
measurement period, and no longer in another (docs/planner.md); ``--idle`` measures it.

``plans_sha256`` digests every planned trajectory of a setting (vehicle id, source, points to the
bit). With ``--deterministic`` (``cbs_deterministic``: the search bounded by expansions, not by the
clock) the plans depend on the code alone, so two commits whose digests agree plan the same; this
is how a change meant to be faster only is checked.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from dsip_ros.commands.run import add_demand_arguments
from dsip_ros.config import DEMAND_READINGS
from dsip_ros.stats import latency_percentiles

LAYOUTS = (4, 6, 8)
DENSITIES = ("MinD", "LowD", "MedD", "HigD", "MaxD")


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    p = bench_subparsers.add_parser("planner", help="planning-query latency vs active vehicles")
    p.add_argument("--layouts", type=int, nargs="+", default=None, choices=LAYOUTS,
                   help="layouts of generated traffic (default: all)")
    p.add_argument("--densities", nargs="+", default=None, choices=DENSITIES,
                   help="densities of generated traffic (default: all)")
    add_demand_arguments(p, several=True)
    p.add_argument("--bag", type=Path, default=None, metavar="BAG",
                   help="plan the vehicle states recorded in this bag (dsip run --record) instead")
    p.add_argument("--warmup", type=float, default=150.0, metavar="S",
                   help="simulated seconds before the first timed query: of SUMO traffic, or of the "
                        "bag (default 150)")
    p.add_argument("--queries", type=int, default=25, metavar="N", help="timed queries per setting")
    p.add_argument("--seed", type=int, default=1, help="seed of the scenario's departures")
    p.add_argument("--no-cbs", action="store_true", help="independent sampling + fallback only")
    p.add_argument("--budget", type=float, default=None, metavar="S", help="CBS budget (default: config)")
    p.add_argument("--deterministic", action="store_true",
                   help="cbs_deterministic: plans independent of timing (compare plans_sha256 of commits)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--checkpoint", default="", metavar="PT",
                   help="profile prior checkpoint (default: the shipped one)")
    p.add_argument("--idle", type=float, default=0.0, metavar="S",
                   help="sleep S s before each timed query, as a node waits for the next states "
                        "(default 0: back to back)")
    p.add_argument("--planner-param", action="append", default=[], metavar="NAME:=VALUE",
                   help="any other planner setting (repeatable, as dsip run --planner-param); it has the "
                        "last word over the flags above, e.g. window_policy:=fcfs")
    p.add_argument("--json", action="store_true", help="print the JSON result only")
    p.set_defaults(func=run_bench)


def bench_setting(layout: int, density: str, *, warmup_s: float, queries: int, seed: int, planner,
                  freeze_heap: bool = False, idle_s: float = 0.0, demand_scale: float = 1.0,
                  demand_reading: str = DEMAND_READINGS[0]) -> dict:
    from planner_node.closed_loop import run_closed_loop
    from sim_bridge.scenario import ScenarioSpec, generate_scenario

    every = planner.config.plan_every_steps
    spec = ScenarioSpec.from_layout(layout, density=density, seed=seed, controller="dsip",
                                    duration_s=warmup_s + queries * every * 0.1 + 1.0,
                                    demand_scale=demand_scale, demand_scaling=demand_reading)
    files = generate_scenario(spec)
    rec = run_closed_loop(files, None, spec.duration_s, keep_snapshots_every=every)
    first = round(warmup_s / spec.step_length_s)
    snaps = [s for s in rec.snapshots if s.step >= first][:queries]
    from sim_bridge.session import SumoSession

    session = SumoSession(files)
    try:
        session.start()
        imap = session.intersection_map()
    finally:
        session.close()
    return {"layout": layout, "density": density, "demand_scale": spec.demand_scale,
            "demand_reading": demand_reading, "source": "generated",
            **plan_snapshots(planner, imap, snaps, freeze_heap=freeze_heap, idle_s=idle_s)}


def plan_snapshots(planner, imap, snaps, *, freeze_heap: bool = False, idle_s: float = 0.0,
                   sleep: Callable[[float], None] = time.sleep) -> dict:
    """Plan ``snaps`` one after another on ``imap`` (the map set first), timing each query: the
    figures of one result row, but its layout and density. With ``freeze_heap`` the heap is frozen
    out of full garbage collections first, as the planner node does before it spins
    (``dsip_ros.heap``; the CLI does this, a caller in a test process need not). ``idle_s``:
    ``sleep`` that long before each query (``--idle``)."""
    import numpy as np

    if not (idle_s >= 0 and math.isfinite(idle_s)):
        raise ValueError(f"idle_s must be a finite number of seconds >= 0, got {idle_s!r}")
    from dsip_ros.heap import freeze_startup_heap

    planner.set_map(imap)
    if freeze_heap:
        freeze_startup_heap()
    latencies, cpu, active, fallbacks, conflicts = [], [], [], 0, 0
    stages: dict[str, list[float]] = {}
    digest = hashlib.sha256()
    for snap in snaps:
        if idle_s > 0:
            sleep(idle_s)
        out = planner.plan(snap)
        for tr in out.plan.trajectories:
            digest.update(f"{tr.vehicle_id}\0{tr.source}\0".encode())
            digest.update(np.ascontiguousarray(tr.points_xy_m, dtype=np.float64).tobytes())
        latencies.append(out.report.latency_ms)
        cpu.append(out.report.cpu_ms)
        for name, ms in out.report.stage_ms:
            stages.setdefault(name, []).append(ms)
        active.append(out.report.vehicles_active)
        fallbacks += out.report.fallbacks
        conflicts += out.report.conflicts_found
    return {
        "queries": len(snaps),
        "active_vehicles_mean": round(sum(active) / len(active), 1) if active else 0.0,
        "active_vehicles_max": max(active) if active else 0,
        "latency_ms": latency_percentiles(latencies, ndigits=2),
        # the queries' CPU time in the planning thread: well below latency_ms where it waited for a CPU
        "cpu_ms": latency_percentiles(cpu, ndigits=2),
        "stage_ms_p50": {name: round(statistics.median(v), 2) for name, v in sorted(stages.items())},
        "fallbacks": fallbacks, "root_conflicts": conflicts,
        "plans_sha256": digest.hexdigest(),
    }


class BagTrafficError(ValueError):
    """A bag the benchmark cannot plan: missing, unreadable, or without a map or states."""


def bag_traffic(path: Path, *, every: int, warmup_s: float, queries: int):
    """(map, snapshots, the bag's custom data) of a recorded run: the states of every ``every``-th
    step from ``warmup_s`` simulated seconds on, ``queries`` of them at most, and the last map.
    Raises ``BagTrafficError`` naming what is missing or unreadable."""
    from dsip_msgs.msg import IntersectionMap, VehicleStateArray
    from rclpy.serialization import deserialize_message

    from dsip_ros import conversions, topics
    from dsip_ros.bag.errors import BagError
    from dsip_ros.bag.reader import BagReader

    imap, snaps = None, []
    try:
        with BagReader(path) as reader:
            custom = reader.metadata.custom
            for m in reader.messages([topics.MAP, topics.VEHICLE_STATES]):
                cls = IntersectionMap if m.topic == topics.MAP else VehicleStateArray
                try:
                    msg = deserialize_message(m.data, cls)
                    if m.topic == topics.MAP:
                        imap = conversions.map_from_msg(msg)
                        continue
                    if msg.step % every or conversions.time_from_msg(msg.header.stamp) < warmup_s - 1e-9:
                        continue
                    snaps.append(conversions.snapshot_from_msg(msg))
                except Exception as exc:  # rclpy raises bare exceptions for bad CDR
                    raise BagTrafficError(f"{path}: a {m.topic} message (log time {m.log_time_ns} ns) cannot "
                                     f"be read as {cls.__name__}: {exc}") from exc
                if len(snaps) >= queries and imap is not None:
                    break
    except BagError as exc:
        raise BagTrafficError(str(exc)) from exc
    if imap is None:
        raise BagTrafficError(f"{path} has no {topics.MAP} message: record the run with `dsip run --record` "
                         "(the recorder keeps the latched map)")
    if not snaps:
        raise BagTrafficError(f"{path} has no {topics.VEHICLE_STATES} message of a planning step after "
                         f"{warmup_s:g} s: lower --warmup or record a longer run")
    return imap, snaps, custom


def bag_demand(custom) -> dict:
    """The demand a bag's run had, from its custom data: a bag recorded before the demand scale
    (a density but no demand_scale) ran Table I as it stands; one without either, None."""
    try:
        scale = float(custom["demand_scale"])
    except (KeyError, ValueError):
        scale = 1.0 if "density" in custom else None
    reading = custom.get("demand_reading", DEMAND_READINGS[0] if scale is not None else None)
    return {"demand_scale": scale, "demand_reading": reading}


def bench_bag(path: Path, *, warmup_s: float, queries: int, planner, freeze_heap: bool = False,
              idle_s: float = 0.0) -> dict:
    """One result row planned on a bag's recorded states (``bag_traffic``)."""
    imap, snaps, custom = bag_traffic(path, every=planner.config.plan_every_steps, warmup_s=warmup_s,
                                      queries=queries)
    layout = custom.get("layout")
    return {"layout": int(layout) if layout and layout.isdigit() else None,
            "density": custom.get("density"), **bag_demand(custom), "source": f"bag:{path}",
            **plan_snapshots(planner, imap, snaps, freeze_heap=freeze_heap, idle_s=idle_s)}


def run_bench(args: argparse.Namespace) -> int:
    import os

    from dsip_ros.cli import CliError
    from dsip_ros.commands.run import demand_scales_from_args, planner_params_from
    from planner_node.config import PlannerConfig
    from planner_node.query import Planner
    from planner_node.sampling.trajectories import build_profile_sampler

    generated_only = (args.layouts or args.densities or args.demand_scales != [1.0]
                      or args.demand_reading != DEMAND_READINGS[0])
    if args.bag is not None and generated_only:
        raise CliError("--bag plans the bag's own traffic: leave out --layouts and --densities (and "
                       "--demand-scales, --demand-reading)")
    scales = demand_scales_from_args(args)
    if args.queries < 1:
        raise CliError(f"--queries must be >= 1, got {args.queries}")
    if not (args.idle >= 0 and math.isfinite(args.idle)):
        raise CliError(f"--idle must be a number of seconds >= 0, got {args.idle}")
    if args.bag is not None:
        settings = [None]
    else:
        settings = [(lay, den, x) for lay in args.layouts or LAYOUTS for den in args.densities or DENSITIES
                    for x in scales]
    changes = {"use_cbs": not args.no_cbs, "torch_threads": args.threads,
               "profile_checkpoint": args.checkpoint, "cbs_deterministic": args.deterministic}
    if args.budget is not None:
        changes["cbs_budget_s"] = args.budget
    try:
        params = dict(planner_params_from(args.planner_param))
    except ValueError as exc:
        raise CliError(f"bad --planner-param: {exc}") from exc
    try:
        cfg = PlannerConfig.from_params({**changes, **params})
        sampler = build_profile_sampler(cfg)
    except (ValueError, RuntimeError, OSError) as exc:
        raise CliError(f"cannot build the planner: {exc}") from exc
    results = []
    for setting in settings:
        planner = Planner(cfg, profile_sampler=sampler)
        if setting is None:
            try:
                r = bench_bag(args.bag, warmup_s=args.warmup, queries=args.queries, planner=planner,
                              freeze_heap=True, idle_s=args.idle)
            except BagTrafficError as exc:
                raise CliError(f"cannot bench on the bag: {exc}") from exc
        else:
            layout, density, scale = setting
            r = bench_setting(layout, density, warmup_s=args.warmup, queries=args.queries, seed=args.seed,
                              planner=planner, freeze_heap=True, idle_s=args.idle, demand_scale=scale,
                              demand_reading=args.demand_reading)
        results.append(r)
        if not args.json:
            lat = r["latency_ms"]
            scale = "" if r["demand_scale"] in (None, 1.0) else f" x{r['demand_scale']:g}"
            print(f"layout {r['layout']} {r['density'] or '-':5s}{scale}: "
                  f"{r['active_vehicles_mean']:6.1f} vehicles "
                  f"(max {r['active_vehicles_max']}), latency ms p50 {lat['p50']:.1f} "
                  f"p95 {lat['p95']:.1f} "
                  f"p99 {lat['p99']:.1f} max {lat['max']:.1f}, fallbacks {r['fallbacks']}",
                  file=sys.stderr, flush=True)
    out = {"results": results, "config": {"use_cbs": cfg.use_cbs, "cbs_budget_s": cfg.cbs_budget_s,
                                           "threads": args.threads,
                                           "cbs_deterministic": cfg.cbs_deterministic,
                                           "warmup_s": args.warmup, "queries": args.queries,
                                           "idle_s": args.idle, "planner_params": params,
                                           "seed": args.seed, "cpus": os.cpu_count(),
                                           "bag": str(args.bag) if args.bag is not None else None,
                                           "checkpoint": args.checkpoint or "shipped"}}
    print(json.dumps(out, indent=None if args.json else 2))
    return 0
