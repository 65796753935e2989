"""``dsip bench run``: real-time factor of `dsip run` in lockstep with executors attached.

Each setting is run ``--repeats`` times through the real processes (bridge, executor host(s) with
one node per vehicle, fixed-time controller unless told otherwise); the figure is the median.
RTF = simulated seconds / wall seconds of the bridge's stepping loop (start-up excluded, reported
beside it). Peak memory = the sum over child processes of their peak RSS (VmHWM).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from dsip_ros.commands.run import add_demand_arguments

SETTINGS = (("4", "MedD", 10.0), ("8", "MaxD", 2.0))   # (layout, density, RTF goal on 2 cores)


def register_bench(bench_subparsers: argparse._SubParsersAction) -> None:
    p = bench_subparsers.add_parser(
        "run", help="real-time factor of `dsip run` (lockstep)"
    )
    p.add_argument("--duration", type=float, default=300.0, metavar="S", help="simulated s per run")
    p.add_argument("--repeats", type=int, default=1, help="runs per setting")
    p.add_argument("--controller", default="fixed-time", choices=("fixed-time", "sumo-unregulated", "dsip"),
                   help="controller of the runs")
    p.add_argument("--settings", nargs="*", default=None, metavar="LAYOUT:DENSITY",
                   help="e.g. 4:MedD 8:MaxD (default: both)")
    add_demand_arguments(p)
    p.add_argument("--executor-hosts", type=int, default=1, metavar="N", help="executor host processes")
    p.add_argument("--no-vehicle-nodes", action="store_true", help="hosts without per-vehicle nodes")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR", help="keep run outputs under DIR")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def _settings(args: argparse.Namespace) -> list[tuple[int, str, float | None]]:
    from dsip_ros.cli import CliError

    if not args.settings:
        return [(int(layout), density, goal) for layout, density, goal in SETTINGS]
    out = []
    goals = {(int(la), d): g for la, d, g in SETTINGS}
    for item in args.settings:
        try:
            layout_text, density = item.split(":")
            out.append((int(layout_text), density, goals.get((int(layout_text), density))))
        except ValueError as exc:
            raise CliError(f"--settings takes LAYOUT:DENSITY like 8:MaxD, got {item!r}") from exc
    return out


def _children_cpu_s() -> float:
    """User + system CPU seconds of every child process this process has waited for."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from dsip_ros.commands.run import check_components, demand_scales_from_args, launch
    from dsip_ros.config import RunConfig, ScenarioChoice, demand_suffix

    if args.repeats < 1:
        raise CliError(f"--repeats must be >= 1, got {args.repeats}")
    (scale,) = demand_scales_from_args(args)
    reading = args.demand_reading
    suffix = demand_suffix(scale, reading)
    root = args.keep or Path(tempfile.mkdtemp(prefix="dsip-bench-run-"))
    results = []
    for layout, density, goal in _settings(args):
        if suffix:      # the RTF goals are those of Table I's settings as they stand
            goal = None
        rtfs, walls, totals, rss, active, misses, cpus = [], [], [], [], [], [], []
        for rep in range(args.repeats):
            try:
                cfg = RunConfig(
                    scenario=ScenarioChoice(layout=layout, density=density, controller=args.controller,
                                            seed=rep, duration_s=args.duration, demand_scale=scale,
                                            demand_reading=reading),
                    out_dir=(root / f"layout{layout}-{density}{suffix}-rep{rep}").resolve(),
                    executor_hosts=args.executor_hosts, vehicle_nodes=not args.no_vehicle_nodes,
                    progress=False,
                )
            except ValueError as exc:
                raise CliError(f"bad benchmark setting: {exc}") from exc
            check_components(cfg)
            t0 = time.monotonic()
            cpu0 = _children_cpu_s()
            res = launch(cfg)
            cpus.append(_children_cpu_s() - cpu0)
            totals.append(time.monotonic() - t0)
            m = res.metrics
            rtfs.append(float(m["real_time_factor"]))
            walls.append(float(m["wall_time_s"]))
            rss.append(float(m.get("peak_rss_mb_all_children", 0.0)))
            host = json.loads((cfg.out_dir / "executor_host_0.json").read_text())
            active.append(int(host["max_active_vehicles"]) * args.executor_hosts)
            ls = m["lockstep"]
            misses.append(int(ls["host_misses_total"]) + int(ls["plan_misses"]))
            if not args.json:
                print(f"layout {layout} {density}{demand_suffix(scale, reading, ' ')} rep {rep}: "
                      f"RTF {rtfs[-1]:.2f} (stepping {walls[-1]:.1f} s, "
                      f"total {totals[-1]:.1f} s), CPU {cpus[-1]:.1f} s, peak RSS {rss[-1]:.0f} MiB",
                      file=sys.stderr, flush=True)
        rtf = statistics.median(rtfs)
        results.append({
            "layout": layout, "density": density, "demand_scale": scale, "demand_reading": reading,
            "controller": args.controller,
            "duration_s": args.duration, "repeats": args.repeats, "executor_hosts": args.executor_hosts,
            "vehicle_nodes": not args.no_vehicle_nodes,
            "real_time_factor": {"median": rtf, "min": min(rtfs), "max": max(rtfs)},
            "goal_rtf": goal, "meets_goal": None if goal is None else rtf >= goal,
            "stepping_wall_s_median": statistics.median(walls),
            # CPU seconds of all the run's processes per simulated second (start-up included): a
            # figure the machine's other load does not distort; 1 / it is the RTF the run would reach
            # if its processes never waited for each other nor for other programs
            "cpu_s_per_sim_s_median": statistics.median(cpus) / args.duration,
            "cpu_bound_rtf": args.duration / statistics.median(cpus) if statistics.median(cpus) > 0 else None,
            "total_wall_s_median": statistics.median(totals),
            "peak_rss_mb_median": statistics.median(rss),
            "max_active_vehicles": max(active),
            "lockstep_misses": sum(misses),
        })
    if args.json:
        print(json.dumps({"results": results}, indent=2))
    else:
        print(f"{'layout':>6} {'density':>7} {'RTF':>7} {'goal':>5} {'CPU-bound RTF':>13} {'active':>6} "
              f"{'peak RSS':>9} {'misses':>6}")
        for r in results:
            goal = "-" if r["goal_rtf"] is None else f"{r['goal_rtf']:.0f}"
            cpu_rtf = "-" if r["cpu_bound_rtf"] is None else f"{r['cpu_bound_rtf']:.2f}"
            print(f"{r['layout']:>6} {r['density']:>7} {r['real_time_factor']['median']:7.2f} {goal:>5} "
                  f"{cpu_rtf:>13} {r['max_active_vehicles']:>6} {r['peak_rss_mb_median']:7.0f} MB "
                  f"{r['lockstep_misses']:>6}")
    return 0
