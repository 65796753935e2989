"""In-process closed loop without ROS: SumoSession -> Planner every 4 steps -> executor -> SUMO.

The same pure pieces that ``dsip run --controller dsip`` wires over DDS (A's SumoSession and
MetricsCollector, this package's Planner, B's pure executor), stepped in one process in lockstep
order: the states of step k are planned when k % plan_every_steps == 0, and the commands executed
in step k + 1 target each vehicle's latest trajectory at the end of step k + 1. It serves
``dsip bench planner`` (recorded states and latencies on real traffic) and quick experiments; the
deliverable runs go through ``dsip run`` (``dsip experiments``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from dsip_ros import types as t
from planner_node.query import Planner
from planner_node.report import QueryReport


@dataclass
class LoopResult:
    metrics: dict
    reports: list[QueryReport] = field(default_factory=list)
    snapshots: list[t.StateSnapshot] = field(default_factory=list)
    wall_s: float = 0.0


def run_closed_loop(files, planner: Planner | None, duration_s: float, *,
                    keep_snapshots_every: int = 0,
                    on_report: Callable[[QueryReport], None] | None = None,
                    output_dir: Path | None = None) -> LoopResult:
    """Run ``files`` for ``duration_s``; ``planner=None`` lets SUMO drive (states recording only).

    ``output_dir`` keeps SUMO's outputs there (``tripinfo.xml``, ``sumo-messages.log``); without it
    they go to a temporary directory that is removed at the end."""
    from sim_bridge.metrics import MetricsCollector
    from sim_bridge.session import SumoSession
    from vehicle_agents.executor import Bounds, command_for_step

    session = SumoSession(files, output_dir=output_dir)
    result = LoopResult(metrics={})
    t0 = time.perf_counter()
    try:
        session.start()
        imap = session.intersection_map()
        bounds = Bounds.from_tuple(imap.bounds_m)
        collector = MetricsCollector.for_session(session)
        if planner is not None:
            planner.set_map(imap)
        latest: dict[str, t.Trajectory] = {}
        n_steps = round(duration_s / files.spec.step_length_s)
        every = planner.config.plan_every_steps if planner is not None else 1
        for _ in range(n_steps):
            r = session.step()
            snap = r.snapshot
            collector.update(snap, r.departed_ids, r.arrived_ids, r.pending_ids, r.sumo_warnings)
            if keep_snapshots_every and snap.step % keep_snapshots_every == 0:
                result.snapshots.append(snap)
            if planner is None:
                continue
            if (snap.step + 1) % every == 0:
                planner.note_positions(snap.step, {v.id: (v.x_m, v.y_m) for v in snap.vehicles})
            if snap.step % every == 0:
                outcome = planner.plan(snap)
                latest = {tr.vehicle_id: tr for tr in outcome.plan.trajectories}
                result.reports.append(outcome.report)
                if on_report is not None:
                    on_report(outcome.report)
            next_step = session.next_step_index
            target_time = snap.time_s + snap.step_length_s
            for v in snap.vehicles:
                cmd = command_for_step(v.id, next_step, target_time, latest.get(v.id), bounds, v.heading_rad)
                session.apply_command(cmd)
    finally:
        session.close()
    # the warnings SUMO logged in its last buffered block reach the log only when it closes
    collector.add_sumo_warnings(session.warnings_at_close.emergency_braking)
    result.metrics = collector.result().with_wall_time(time.perf_counter() - t0).to_json_dict()
    result.metrics["rejections"] = session.rejections.as_dict()
    result.wall_s = time.perf_counter() - t0
    return result
