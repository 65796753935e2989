"""Progress bar and end-of-run summary table for `dsip run`. Pure text formatting."""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass

PROGRESS_PREFIX = "PROGRESS "


@dataclass(frozen=True)
class Progress:
    time_s: float
    duration_s: float
    active: int
    wall_s: float
    rtf: float

    @property
    def fraction(self) -> float:
        return 0.0 if self.duration_s <= 0 else min(max(self.time_s / self.duration_s, 0.0), 1.0)


def parse_progress(line: str) -> Progress | None:
    """A bridge ``PROGRESS {json}`` line -> Progress; None for any other or broken line."""
    if not line.startswith(PROGRESS_PREFIX):
        return None
    try:
        d = json.loads(line[len(PROGRESS_PREFIX):])
        return Progress(float(d["t"]), float(d["duration"]), int(d["active"]), float(d["wall"]),
                        float(d["rtf"]))
    except (ValueError, KeyError, TypeError):
        return None


def render_bar(p: Progress, width: int = 30) -> str:
    filled = round(p.fraction * width)
    bar = "#" * filled + "-" * (width - filled)
    return (f"[{bar}] {p.fraction * 100:5.1f}%  sim {p.time_s:7.1f}/{p.duration_s:.0f} s  "
            f"RTF {p.rtf:5.1f}  active {p.active:4d}  wall {p.wall_s:6.1f} s")


SUMMARY_FIELDS = (
    ("controller", "controller", "{}"),
    ("layout", "layout", "{}"),
    ("density", "density", "{}"),
    ("demand scale", "demand_scale", "{:g}"),
    ("demand reading", "demand_reading", "{}"),
    ("seed", "seed", "{}"),
    ("simulated", "duration_s", "{:.1f} s"),
    ("vehicles departed", "vehicles_departed", "{}"),
    ("vehicles arrived", "vehicles_arrived", "{}"),
    ("waiting to enter", "vehicles_waiting_to_enter", "{}"),
    ("mean time loss", "mean_time_loss_s", "{:.2f} s"),
    ("mean depart delay", "mean_depart_delay_s", "{:.2f} s"),
    ("mean total delay", "mean_total_delay_s", "{:.2f} s"),
    ("mean speed", "mean_speed_mps", "{:.2f} m/s"),
    ("throughput", "throughput_veh_per_h", "{:.0f} veh/h"),
    ("gap violations (<1.5 m)", "gap_violations", "{}"),
    ("min gap", "min_gap_m", "{:.2f} m"),
    ("abrupt decelerations", "abrupt_decelerations", "{}"),
    ("stops per vehicle", "stops_per_vehicle", "{:.2f}"),
    ("never stopped", "never_stopped_share", "{:.1%}"),
    ("command rejections", "command_rejections_total", "{}"),
    ("lockstep misses", "lockstep_misses", "{}"),
    ("late plan switches", "late_plan_switches", "{}"),
    ("planner queries", "planner_queries", "{}"),
    ("planner fallbacks", "fallbacks", "{}"),
    ("wall time", "wall_time_s", "{:.1f} s"),
    ("real-time factor", "real_time_factor", "{:.2f}"),
)


def summary_rows(metrics: Mapping) -> list[tuple[str, str]]:
    flat = dict(metrics)
    realtime = flat.get("sync") == "realtime"
    lockstep = flat.get("lockstep")
    # in realtime nothing waits: a plan "missing" at its states' step is the normal case there (it
    # starts lead_steps later), and what counts is whether executors got it before its start
    if isinstance(lockstep, Mapping) and not realtime:
        flat["lockstep_misses"] = lockstep.get("host_misses_total", 0) + lockstep.get("plan_misses", 0)
    executors = flat.get("executors")
    if isinstance(executors, Mapping) and realtime:
        flat["late_plan_switches"] = executors.get("late_switches")
    rows = []
    for label, key, fmt in SUMMARY_FIELDS:
        if key not in flat or flat[key] is None:
            continue
        try:
            rows.append((label, fmt.format(flat[key])))
        except (ValueError, TypeError):
            rows.append((label, str(flat[key])))
    return rows


def summary_table(metrics: Mapping) -> str:
    rows = summary_rows(metrics)
    if not rows:
        return "(no metrics)"
    w = max(len(label) for label, _ in rows)
    v = max(len(value) for _, value in rows)
    line = f"+-{'-' * w}-+-{'-' * v}-+"
    out = [line] + [f"| {label:<{w}} | {value:>{v}} |" for label, value in rows] + [line]
    return "\n".join(out)
