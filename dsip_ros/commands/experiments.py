"""``dsip experiments``: the README table of issue 5 (DSIP vs fixed-time over DDS, plus ablations).

Every row is one real ``dsip run`` (bridge, executor host(s) and, for DSIP, the planner as separate
processes over DDS, lockstep), so the numbers are those of the deployment, not of an offline loop.
Settings: layouts x densities x seeds for ``dsip`` and ``fixed-time``; with ``--ablations`` also
``dsip`` without CBS (independent diffusion + the safety fallback) and ``dsip`` with guidance only
(no learned prior, lambda_p = 0) at 4-lane MedD and 8-lane MaxD. Results go to
``OUT/<row>/metrics.json``; the table (markdown) to stdout and ``OUT/table.md``, all rows to
``OUT/results.json``. ``--demand-scales`` runs every row at each multiplier of Table I's density
(``--demand-reading`` says how eq. 1's n is read); a row's directory names its demand when it is
not Table I's as it stands (``L4-MedD-s0-dsip-1000s-x0.5``). Rows whose ``metrics.json`` already
exists are reused (``--force`` reruns), so a long sweep can be resumed. The seed's setting is
``--duration 1000`` (the default).
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from dsip_ros.commands.run import add_demand_arguments
from dsip_ros.config import PLANNER_VARIANTS, demand_scale_text, demand_suffix

LAYOUTS = (4, 6, 8)
DENSITIES = ("MinD", "LowD", "MedD", "HigD", "MaxD")
ABLATION_SETTINGS = ((4, "MedD"), (8, "MaxD"))


@dataclass(frozen=True)
class Variant:
    name: str
    controller: str
    planner_params: tuple[str, ...] = ()


DSIP = Variant("dsip", "dsip")
FIXED = Variant("fixed-time", "fixed-time")
DSIP_FCFS = Variant("dsip-fcfs", "dsip", PLANNER_VARIANTS["dsip-fcfs"])
DSIP_PHASES = Variant("dsip-phases", "dsip", PLANNER_VARIANTS["dsip-phases"])
NO_CBS = Variant("dsip-no-cbs", "dsip", ("use_cbs:=false",))
GUIDANCE_ONLY = Variant("dsip-guidance-only", "dsip", ("low_level:=guidance_only",))
CONTROLLER_VARIANTS = (DSIP, DSIP_FCFS, DSIP_PHASES, FIXED)


Row = tuple[int, str, float, int, Variant]     # layout, density, demand scale, seed, variant


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("experiments",
                              help="DSIP vs fixed-time (and ablations) over DDS: the README table")
    p.add_argument("--layouts", type=int, nargs="+", default=list(LAYOUTS), choices=LAYOUTS)
    p.add_argument("--densities", nargs="+", default=list(DENSITIES), choices=DENSITIES)
    p.add_argument("--seeds", type=int, nargs="+", default=[1])
    add_demand_arguments(p, several=True)
    p.add_argument("--duration", type=float, default=1000.0, metavar="S",
                   help="simulated seconds (default 1000)")
    p.add_argument("--controllers", nargs="+", default=["dsip", "fixed-time"],
                   choices=[v.name for v in CONTROLLER_VARIANTS],
                   help="default: dsip fixed-time")
    p.add_argument("--ablations", action="store_true",
                   help="add dsip-no-cbs and dsip-guidance-only at 4-lane MedD and 8-lane MaxD")
    p.add_argument("--only-ablations", action="store_true", help="run the ablation rows only")
    p.add_argument("--ablation-at", action="append", default=None, metavar="LAYOUT:DENSITY",
                   help="where the ablations run (repeatable; default 4:MedD and 8:MaxD)")
    p.add_argument("--out", type=Path, default=Path("runs/experiments"), metavar="DIR")
    p.add_argument("--lockstep-timeout", type=float, default=30.0, metavar="S",
                   help="wall seconds a step may wait for plans/commands (default 30: a slow query is "
                        "not a miss)")
    p.add_argument("--force", action="store_true", help="rerun rows whose metrics.json exists")
    p.add_argument("--planner-param", action="append", default=[], metavar="NAME:=VALUE",
                   help="extra dsip-planner ROS parameter for every DSIP row (repeatable), e.g. "
                        "checkpoint:=/path/prior.pt")
    p.add_argument("--dry-run", action="store_true", help="list the rows, run nothing")
    p.add_argument("--table-only", action="store_true",
                   help="run nothing: build the table from the rows that have a metrics.json and list "
                        "the others as not run")
    p.set_defaults(func=run)


def plan_rows(args: argparse.Namespace) -> list[Row]:
    variants = [v for v in CONTROLLER_VARIANTS if v.name in args.controllers]
    scales = getattr(args, "demand_scales", [1.0])
    rows = []
    if not args.only_ablations:
        for layout in args.layouts:
            for density in args.densities:
                for scale in scales:
                    for seed in args.seeds:
                        rows.extend((layout, density, scale, seed, v) for v in variants)
    settings = ABLATION_SETTINGS
    if args.ablation_at:
        try:
            settings = tuple((int(a.split(":")[0]), a.split(":")[1]) for a in args.ablation_at)
        except (IndexError, ValueError) as exc:
            from dsip_ros.cli import CliError

            raise CliError(
                f"--ablation-at wants LAYOUT:DENSITY such as 4:MedD, got {args.ablation_at}"
            ) from exc
    if args.ablations or args.only_ablations:
        for layout, density in settings:
            for scale in scales:
                for seed in args.seeds:
                    rows.extend((layout, density, scale, seed, v) for v in (NO_CBS, GUIDANCE_ONLY))
    return rows


def row_name(layout: int, density: str, scale: float, seed: int, variant: Variant, duration_s: float,
             reading: str) -> str:
    """A row's directory: ``L4-MedD-s0-dsip-1000s``, with ``-x<scale>`` and ``-per-movement`` after
    it for another demand (so scales never share a directory)."""
    return f"L{layout}-{density}-s{seed}-{variant.name}-{duration_s:g}s{demand_suffix(scale, reading)}"


COLUMNS = (
    ("layout", "layout"), ("density", "density"), ("demand scale", "demand_scale"),
    ("demand reading", "demand_reading"), ("controller", "controller"), ("seed", "seed"),
    ("mean time loss s", "mean_time_loss_s"), ("mean depart delay s", "mean_depart_delay_s"),
    ("mean total delay s", "mean_total_delay_s"),
    ("mean speed m/s", "mean_speed_mps"), ("throughput veh/h", "throughput_veh_per_h"),
    ("gap violations", "gap_violations"), ("abrupt decel.", "abrupt_decelerations"),
    ("stops/veh", "stops_per_vehicle"), ("never stopped", "never_stopped_share"),
    ("planner p50/p99 ms", "planner_latency"), ("fallbacks", "fallbacks"),
)


METRIC_COLUMNS = tuple(key for _, key in COLUMNS[6:-2])   # the metrics.json figures (not the planner's)


def table_row(layout: int, density: str, seed: int, variant: Variant, metrics: dict, *,
              demand_scale: float = 1.0, demand_reading: str = "lanes-per-direction") -> dict:
    planner = metrics.get("planner") or {}
    lat = planner.get("planner_latency_ms") or metrics.get("planner_latency_ms")
    row = {"layout": layout, "density": density, "demand_scale": demand_scale,
           "demand_reading": demand_reading, "controller": variant.name, "seed": seed}
    for key in METRIC_COLUMNS:
        row[key] = metrics.get(key)
    row["planner_latency"] = f"{lat['p50']:.0f}/{lat['p99']:.0f}" if lat else "-"
    dsip = variant.controller == "dsip"
    row["fallbacks"] = planner.get("fallbacks", metrics.get("fallbacks", "-")) if dsip else "-"
    row["duration_s"] = metrics.get("duration_s")
    return row


def row_revision(row_dir: Path) -> str | None:
    """The commit a row ran from (``run_config.json``'s ``source_revision``); ``None`` for rows
    that predate it or whose config cannot be read (the table still shows their figures)."""
    try:
        return json.loads((row_dir / "run_config.json").read_text()).get("source_revision")
    except (OSError, ValueError, AttributeError):
        return None


def revisions_line(rows: list[dict]) -> str:
    """One line naming the commits the rows came from, with how many rows each."""
    counts: dict[str, int] = {}
    for r in rows:
        key = r.get("source_revision") or "not recorded"
        counts[key] = counts.get(key, 0) + 1
    return "Rows from: " + ", ".join(f"{k} ({n})" for k, n in counts.items())


def markdown(rows: list[dict]) -> str:
    def fmt(key: str, v) -> str:
        if key == "demand_scale" and isinstance(v, int | float):
            return demand_scale_text(v)
        if isinstance(v, float):
            return f"{v:.2f}"
        return "-" if v is None else str(v)

    lines = ["| " + " | ".join(h for h, _ in COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(fmt(k, r.get(k)) for _, k in COLUMNS) + " |" for r in rows]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from dsip_ros.cli import CliError
    from dsip_ros.commands.run import (
        check_components,
        check_planner_params,
        demand_scales_from_args,
        launch,
        planner_params_from,
    )
    from dsip_ros.config import RunConfig, ScenarioChoice

    args.demand_scales = demand_scales_from_args(args)   # every scale checked before the first row
    reading = args.demand_reading
    rows = plan_rows(args)
    params = {}
    for v in {v for *_, v in rows if v.controller == "dsip"}:
        try:      # every DSIP variant's parameters checked before the first row starts
            params[v] = planner_params_from([*v.planner_params, *args.planner_param])
        except ValueError as exc:
            raise CliError(f"bad --planner-param: {exc}") from exc
        check_planner_params(params[v])
    if args.dry_run:
        for layout, density, scale, seed, v in rows:
            print(f"layout {layout} {density}{demand_suffix(scale, reading, ' ')} seed {seed} {v.name} "
                  f"{' '.join(v.planner_params)}")
        return 0
    out_root = args.out.resolve()
    out_root.mkdir(parents=True, exist_ok=True)
    results = []
    not_run: list[str] = []
    for layout, density, scale, seed, variant in rows:
        out = out_root / row_name(layout, density, scale, seed, variant, args.duration, reading)
        metrics_file = out / "metrics.json"
        if args.table_only and not metrics_file.exists():
            not_run.append(out.name)
            continue
        if not args.table_only and (args.force or not metrics_file.exists()):
            try:
                cfg = RunConfig(
                    scenario=ScenarioChoice(layout=layout, density=density, controller=variant.controller,
                                            seed=seed, duration_s=args.duration, demand_scale=scale,
                                            demand_reading=reading),
                    out_dir=out, lockstep_timeout_s=args.lockstep_timeout, progress=True,
                    planner_params=params.get(variant, ()),
                )
            except ValueError as exc:
                raise CliError(f"bad experiment settings: {exc}") from exc
            check_components(cfg)
            print(f"running {out.name} ({args.duration:.0f} s simulated)", file=sys.stderr, flush=True)
            launch(cfg)
        metrics = json.loads(metrics_file.read_text())
        row = table_row(layout, density, seed, variant, metrics, demand_scale=scale,
                        demand_reading=reading)
        row["source_revision"] = row_revision(out)
        results.append(row)
        (out_root / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    table = markdown(results)
    if not_run:
        table += "\n\nNot run: " + ", ".join(not_run)
    (out_root / "table.md").write_text(
        f"Command: dsip experiments {' '.join(sys.argv[2:])}\n\n{table}\n\n{revisions_line(results)}\n"
    )
    print(table)
    return 0
