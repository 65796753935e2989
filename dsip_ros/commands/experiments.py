"""``dsip experiments``: a grid of real ``dsip run`` rows (DSIP vs fixed-time, its variants and
ablations), run as Ray tasks; docs/evaluation.md.

Every row is one real ``dsip run`` (bridge, executor host(s) and, for DSIP, the planner as separate
processes over DDS, lockstep), so the numbers are those of the deployment, not of an offline loop.
The grid comes from a campaign file (``dsip experiments campaigns/paper.toml``; dsip_ros.campaign.spec
says its keys) or from flags (layouts x densities x demand scales x seeds x controllers), or both:
each flag given replaces that key of the file. ``--ablations`` adds ``dsip`` without CBS at 4-lane
MedD and 8-lane MaxD.

The rows run as Ray tasks (dsip_ros.campaign.engine): a local Ray instance sized to the CPUs
(``--workers N`` caps it) or a cluster (``--address``). A row whose ``metrics.json`` exists and
whose ``run_config.json`` matches is skipped (``--force`` reruns), a failed row is retried once
and then reported with the tail of its ``run.log``. Outputs under OUT: each row's directory
(``L4-MedD-s0-dsip-1000s``, ``-x0.5`` for another demand scale), ``results.parquet`` and
``results.csv`` (one tidy row per run, dsip_ros.campaign.results), ``timeseries.parquet``,
``results.json`` and ``table.md`` (the per-row table). ``dsip report OUT`` summarises them.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

from dsip_ros.campaign.spec import (
    ABLATION_VARIANTS,
    CONTROLLER_VARIANTS,
    DSIP,
    DSIP_BATCH,
    FIXED,
    NO_CBS,
    Campaign,
    CampaignError,
    Row,
    Variant,
    load_campaign,
)
from dsip_ros.commands.run import add_demand_arguments
from dsip_ros.config import DEMAND_READINGS, demand_scale_text, demand_suffix

__all__ = ["ABLATION_VARIANTS", "CONTROLLER_VARIANTS", "DSIP", "DSIP_BATCH", "FIXED", "NO_CBS", "Variant"]

LAYOUTS = (4, 6, 8)
DENSITIES = ("MinD", "LowD", "MedD", "HigD", "MaxD")
ABLATION_SETTINGS = ((4, "MedD"), (8, "MaxD"))
DEFAULT_OUT = Path("runs/experiments")
LOCKSTEP_TIMEOUT_S = 30.0


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "experiments", help="a campaign: a grid of dsip runs as Ray tasks",
        description="Run a grid of dsip run rows as Ray tasks. CAMPAIGN is a TOML file (campaigns/*.toml; "
                    "docs/evaluation.md); the grid flags build or change it: a flag given overrides that "
                    "key of the campaign file (--layouts: layouts, --seeds: seeds, --duration: duration_s, "
                    "--out: out, ...). Finished rows are skipped, so a stopped campaign resumes.")
    p.add_argument("campaign", nargs="?", type=Path, metavar="CAMPAIGN.toml",
                   help="campaign file (keys: layouts, densities, demand_scales, demand_reading, "
                        "controllers, [variants.NAME], seeds, duration_s, out)")
    p.add_argument("--layouts", type=int, nargs="+", default=None, metavar="L",
                   help="4 6 8 (default all; overrides the file's layouts)")
    p.add_argument("--densities", nargs="+", default=None, metavar="D",
                   help="MinD LowD MedD HigD MaxD (default all; overrides densities)")
    p.add_argument("--seeds", type=int, nargs="+", default=None, metavar="S",
                   help="default 1 (overrides seeds)")
    add_demand_arguments(p, several=True)
    p.set_defaults(demand_scales=None, demand_reading=None)
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated seconds (default 1000; overrides duration_s)")
    p.add_argument("--controllers", nargs="+", default=None, metavar="NAME",
                   help=f"{', '.join(v.name for v in CONTROLLER_VARIANTS)} or a variant of the campaign file "
                        "(default: dsip fixed-time; overrides controllers)")
    p.add_argument("--ablations", action="store_true",
                   help="add dsip-no-cbs at 4-lane MedD and 8-lane MaxD")
    p.add_argument("--only-ablations", action="store_true", help="run the ablation rows only")
    p.add_argument("--ablation-at", action="append", default=None, metavar="LAYOUT:DENSITY",
                   help="where the ablations run (repeatable; default 4:MedD and 8:MaxD)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="output directory (default: the file's out, else runs/<campaign name>, else "
                        "runs/experiments)")
    p.add_argument("--lockstep-timeout", type=float, default=LOCKSTEP_TIMEOUT_S, metavar="S",
                   help="wall seconds a step may wait for plans/commands (default 30: a slow query is "
                        "not a miss)")
    p.add_argument("--force", action="store_true", help="rerun rows that have finished")
    p.add_argument("--planner-param", action="append", default=[], metavar="NAME:=VALUE",
                   help="extra dsip-planner ROS parameter for every DSIP row (repeatable), e.g. "
                        "checkpoint:=/path/prior.pt")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="rows at a time (default: the CPUs of the local Ray instance, or of the cluster)")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="join a Ray cluster instead of starting a local instance: auto, or "
                        "ray://HOST:10001 (OUT must then be a path every node sees)")
    p.add_argument("--dry-run", action="store_true", help="list the rows, run nothing")
    p.add_argument("--table-only", action="store_true",
                   help="run nothing: build the tables from the rows that have a metrics.json and list "
                        "the others as not run")
    p.add_argument("--no-progress", action="store_true", help="no progress bar (a line per row instead)")
    p.set_defaults(func=run)


FLAG_KEYS = (("layouts", "layouts"), ("densities", "densities"), ("demand_scales", "demand_scales"),
             ("demand_reading", "demand_reading"), ("controllers", "controllers"), ("seeds", "seeds"),
             ("duration", "duration_s"))


def campaign_from_args(args: argparse.Namespace) -> Campaign:
    """The campaign file (if any) with each given flag replacing its key; CliError naming the key."""
    from dsip_ros.cli import CliError
    from dsip_ros.commands.run import demand_scales_from_args

    if args.demand_scales is not None:     # each flag's scale checked as every verb checks it
        args.demand_scales = demand_scales_from_args(args)
    try:
        base = load_campaign(args.campaign) if args.campaign else Campaign()
        changes = {key: (tuple(v) if isinstance(v, list) else v)
                   for flag, key in FLAG_KEYS if (v := getattr(args, flag, None)) is not None}
        if changes:
            source = f"{args.campaign} with flags" if args.campaign else "flags"
            if "controllers" in changes:       # variants the flags no longer name stay defined, unused
                changes["variants"] = {k: v for k, v in base.variants.items() if k in changes["controllers"]}
            base = base.replace(source=source, **changes)
        return base
    except CampaignError as exc:
        raise CliError(str(exc)) from exc


def ablation_rows(args: argparse.Namespace, c: Campaign) -> list[Row]:
    from dsip_ros.cli import CliError

    settings = ABLATION_SETTINGS
    if args.ablation_at:
        try:
            settings = tuple((int(a.split(":")[0]), a.split(":")[1]) for a in args.ablation_at)
        except (IndexError, ValueError) as exc:
            raise CliError(
                f"--ablation-at wants LAYOUT:DENSITY such as 4:MedD, got {args.ablation_at}"
            ) from exc
    if not (args.ablations or args.only_ablations):
        return []
    return [Row(layout, density, scale, c.demand_reading, seed, v, c.duration_s)
            for layout, density in settings for scale in c.demand_scales for seed in c.seeds
            for v in ABLATION_VARIANTS]


def plan_rows(args: argparse.Namespace, campaign: Campaign | None = None) -> list[Row]:
    c = campaign or campaign_from_args(args)
    rows = [] if args.only_ablations else c.rows()
    return rows + ablation_rows(args, c)


def out_dir(args: argparse.Namespace, c: Campaign) -> Path:
    if args.out is not None:
        return args.out
    if c.out is not None:
        return c.out
    return Path("runs") / args.campaign.stem if args.campaign else DEFAULT_OUT


def row_name(layout: int, density: str, scale: float, seed: int, variant: Variant, duration_s: float,
             reading: str) -> str:
    """A row's directory: ``L4-MedD-s0-dsip-1000s``, with ``-x<scale>`` and ``-per-movement`` after
    it for another demand (so scales never share a directory)."""
    return Row(layout, density, scale, reading, seed, variant, duration_s).name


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
    from dsip_ros.campaign import engine
    from dsip_ros.cli import CliError

    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be at least 1, got {args.workers}")
    campaign = campaign_from_args(args)
    rows = plan_rows(args, campaign)
    reading = campaign.demand_reading or DEMAND_READINGS[0]
    for v in {r.variant for r in rows if r.variant.controller == "dsip"}:
        try:      # every DSIP variant's parameters checked before the first row starts
            check_planner_params([*v.planner_params, *args.planner_param])
        except ValueError as exc:
            raise CliError(f"bad --planner-param: {exc}") from exc
    if args.dry_run:
        for r in rows:
            print(f"layout {r.layout} {r.density}{demand_suffix(r.demand_scale, reading, ' ')} seed {r.seed} "
                  f"{r.variant.name} {' '.join(r.variant.planner_params)}")
        print(f"{len(rows)} rows", file=sys.stderr)
        return 0
    if not args.table_only:
        _check_components(rows)
    out_root = out_dir(args, campaign).resolve()
    by_name: dict[str, tuple[engine.RowTask, Row]] = {}
    for r in rows:            # a row asked for twice (overlapping ablation settings) runs once
        t = engine.RowTask.of(r, out_root, lockstep_timeout_s=args.lockstep_timeout,
                              extra_planner_params=args.planner_param)
        by_name.setdefault(t.name, (t, r))
    tasks = [t for t, _ in by_name.values()]
    if args.table_only:
        return _write_tables(args, out_root, by_name)
    out_root.mkdir(parents=True, exist_ok=True)

    previous_term = signal.getsignal(signal.SIGTERM)

    def on_term(signum, frame):  # SIGTERM stops the campaign like Ctrl-C
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, on_term)
    backend = engine.RayBackend(workers=args.workers, address=args.address)
    eng = engine.Engine(backend, progress=engine.Progress(enabled=True))
    if args.no_progress:
        eng.progress.stream = _NoTty(sys.stderr)
    print(f"{len(tasks)} rows into {out_root}", file=sys.stderr, flush=True)
    try:
        outcome = eng.run(tasks, force=args.force,
                          on_finished=lambda t, _: _write_tables(args, out_root, by_name, quiet=True))
    finally:
        signal.signal(signal.SIGTERM, previous_term)
    _write_tables(args, out_root, by_name)
    print(f"rows: {len(outcome.finished)} run, {len(outcome.skipped)} skipped (finished before), "
          f"{len(outcome.failed)} failed; {outcome.wall_s:.0f} s", file=sys.stderr)
    if outcome.failed:
        report = engine.failure_report(outcome.failed, out_root)
        (out_root / "failed.txt").write_text(report + "\n")
        print(f"failed rows (each run twice; also in {out_root / 'failed.txt'}):\n{report}", file=sys.stderr)
    if outcome.interrupted:
        raise KeyboardInterrupt
    return 1 if outcome.failed else 0


class _NoTty:
    """A stream that says it is no terminal (plain progress lines)."""

    def __init__(self, stream) -> None:
        self._stream = stream

    def isatty(self) -> bool:
        return False

    def write(self, text: str) -> int:
        return self._stream.write(text)

    def flush(self) -> None:
        self._stream.flush()


def check_planner_params(items: list[str]) -> None:
    from dsip_ros.campaign.spec import check_planner_params as check

    check(items)


def _check_components(rows: list[Row]) -> None:
    from dsip_ros.commands.run import check_components
    from dsip_ros.config import RunConfig, ScenarioChoice

    seen = set()
    for r in rows:
        if r.variant.controller in seen:
            continue
        seen.add(r.variant.controller)
        scenario = ScenarioChoice(controller=r.variant.controller)
        check_components(RunConfig(scenario=scenario, out_dir=Path(".")))


_ROWS: dict[Path, tuple] = {}


def _row_entry(task, r: Row, engine, results) -> tuple | None:
    """A row's tidy record, its timeseries and its results.json row; None when it is not usable."""
    if not engine.row_usable(task):
        return None
    try:
        metrics = json.loads((task.path / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    record = results.result_record(task)
    row = table_row(r.layout, r.density, r.seed, r.variant, metrics, demand_scale=r.demand_scale,
                    demand_reading=r.demand_reading)
    row["source_revision"] = row_revision(task.path)
    return record, (results.timeseries_records(task) if record is not None else []), row


def _write_tables(args: argparse.Namespace, out_root: Path, by_name: dict, *, quiet: bool = False) -> int:
    """results.parquet/.csv, timeseries.parquet, results.json and table.md from every row that has
    a metrics.json; the others listed as not run."""
    from dsip_ros.campaign import engine, results

    records, series, legacy, not_run = [], [], [], []
    for name, (task, r) in by_name.items():
        metrics_file = task.path / "metrics.json"
        try:
            stamp = (metrics_file.stat().st_mtime_ns, (task.path / "run_config.json").stat().st_mtime_ns)
        except OSError:
            stamp = None
        cached = _ROWS.get(metrics_file)
        if stamp is not None and cached is not None and cached[0] == stamp:
            entry = cached[1]          # read once per version of the row (tables rebuilt after each row)
        else:
            entry = _row_entry(task, r, engine, results)
            if stamp is not None:
                _ROWS[metrics_file] = (stamp, entry)
        if entry is None:
            not_run.append(name)
            continue
        record, row_series, row = entry
        if record is not None:
            records.append(record)
            series += row_series
        legacy.append(row)
    out_root.mkdir(parents=True, exist_ok=True)
    if records:
        results.write_results(records, out_root, series)
    (out_root / "results.json").write_text(json.dumps(legacy, indent=2) + "\n")
    table = markdown(legacy)
    if not_run:
        table += "\n\nNot run: " + ", ".join(not_run)
    (out_root / "table.md").write_text(
        f"Command: dsip experiments {' '.join(sys.argv[2:])}\n\n{table}\n\n{revisions_line(legacy)}\n"
    )
    if not quiet:
        print(table)
    return 0
