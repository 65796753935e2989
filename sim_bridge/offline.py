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
        for _ in range(n_steps):
            r = session.step()
            collector.update(r.snapshot, r.departed_ids, r.arrived_ids, r.pending, r.sumo_warnings)
        summary = session.metrics_summary()
    finally:
        session.close()
    wall = time.perf_counter() - t0
    return OfflineRun(metrics=collector.result().with_wall_time(wall),
                      timeseries=tuple(collector.timeseries_rows()), session_summary=summary,
                      tripinfo_file=session.tripinfo_file)


def run_offline(files: ScenarioFiles, duration_s: float | None = None, *,
                sumo: ModuleType | None = None) -> RunMetrics:
    return run_offline_detailed(files, duration_s, sumo=sumo).metrics
