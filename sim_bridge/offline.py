"""``run_offline``: step a SumoSession with no ROS, SUMO driving every vehicle.

The reference for the ROS end-to-end runs (same metrics code) and the workhorse of the tests.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType

from sim_bridge.metrics import MetricsCollector, RunMetrics, TimeseriesRow
from sim_bridge.scenario import ScenarioFiles
from sim_bridge.session import SumoSession


@dataclass(frozen=True)
class OfflineRun:
    metrics: RunMetrics
    timeseries: tuple[TimeseriesRow, ...]
    session_summary: dict
    tripinfo_file: Path | None
    session_step_ms: float = float("nan")     # mean wall time of SumoSession.step()
    metrics_update_ms: float = float("nan")   # mean wall time of MetricsCollector.update()
    mean_active_vehicles: float = float("nan")


def run_offline_detailed(files: ScenarioFiles, duration_s: float | None = None, *,
                         sumo: ModuleType | None = None, output_dir: Path | None = None) -> OfflineRun:
    duration = files.spec.duration_s if duration_s is None else duration_s
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration_s must be > 0, got {duration}")
    n_steps = round(duration / files.spec.step_length_s)
    session = SumoSession(files, sumo=sumo, output_dir=output_dir)
    t0 = time.perf_counter()
    try:
        session.start()
        collector = MetricsCollector.for_session(session)
        step_s = update_s = 0.0
        active = 0
        for _ in range(n_steps):
            a = time.perf_counter()
            r = session.step()
            b = time.perf_counter()
            collector.update(r.snapshot, r.departed_ids, r.arrived_ids, r.pending_ids, r.sumo_warnings)
            update_s += time.perf_counter() - b
            step_s += b - a
            active += len(r.snapshot.vehicles)
    finally:
        session.close()
    # the warnings SUMO logged in its last buffered block reach the log only when it closes
    collector.add_sumo_warnings(session.warnings_at_close.emergency_braking)
    summary = session.metrics_summary()
    wall = time.perf_counter() - t0
    n = max(n_steps, 1)
    return OfflineRun(metrics=collector.result().with_wall_time(wall),
                      timeseries=tuple(collector.timeseries_rows()), session_summary=summary,
                      tripinfo_file=session.tripinfo_file, session_step_ms=1000.0 * step_s / n,
                      metrics_update_ms=1000.0 * update_s / n, mean_active_vehicles=active / n)


def run_offline(files: ScenarioFiles, duration_s: float | None = None, *,
                sumo: ModuleType | None = None) -> RunMetrics:
    return run_offline_detailed(files, duration_s, sumo=sumo).metrics


def timing(run: OfflineRun) -> dict[str, float]:
    return {"session_step_ms": run.session_step_ms, "metrics_update_ms": run.metrics_update_ms,
            "mean_active_vehicles": run.mean_active_vehicles}


def write_outputs(run: OfflineRun, out_dir: Path) -> None:
    """``metrics.json`` and ``timeseries.csv`` in the same shape as ``dsip run`` writes them."""
    import csv
    import json
    from dataclasses import asdict, fields

    out_dir.mkdir(parents=True, exist_ok=True)
    data = run.metrics.to_json_dict()
    data["session"] = run.session_summary
    data["timing"] = timing(run)
    data["source"] = "offline"
    (out_dir / "metrics.json").write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    with open(out_dir / "timeseries.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow([f.name for f in fields(TimeseriesRow)])
        for row in run.timeseries:
            writer.writerow(list(asdict(row).values()))


def main(argv: list[str] | None = None) -> int:
    """``python -m sim_bridge.offline``: one reference run with SUMO driving every vehicle (and the
    signal controller, if any, setting the lights)."""
    import argparse
    import json

    from sim_bridge.scenario import CONTROLLERS, DENSITIES, LAYOUT_PRESETS, ScenarioSpec, generate_scenario

    p = argparse.ArgumentParser(prog="python -m sim_bridge.offline", description=main.__doc__)
    p.add_argument("--layout", type=int, choices=sorted(LAYOUT_PRESETS), default=4)
    p.add_argument("--density", choices=list(DENSITIES), default="MedD")
    p.add_argument("--controller", choices=[c for c in CONTROLLERS if c != "dsip"], default="fixed-time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=1000.0)
    p.add_argument("--demand-scale", type=float, default=1.0,
                   help="multiplier on Table I's density, 0.05..2; default 1")
    p.add_argument("--out", type=Path, default=None, help="write metrics.json and timeseries.csv here")
    args = p.parse_args(argv)
    try:
        spec = ScenarioSpec.from_layout(args.layout, density=args.density, controller=args.controller,
                                        seed=args.seed, duration_s=args.duration,
                                        demand_scale=args.demand_scale)
    except ValueError as exc:
        p.error(str(exc))
    from sim_bridge.signals.learned.checkpoint import CheckpointError

    try:
        run = run_offline_detailed(generate_scenario(spec))
    except CheckpointError as exc:
        p.exit(2, f"{p.prog}: {exc}\n")
    if args.out is not None:
        write_outputs(run, args.out)
    print(json.dumps({**run.metrics.to_json_dict(), "timing": timing(run)}, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
