"""What one planning query reports (``QueryReport``) and what a planner process makes of all of them
(``PlannerStats``: ``planner.json`` and ``planner_queries.csv``), without ROS.

Every field of ``QueryReport`` says how it adds up over the queries (``AGGREGATE`` in its
metadata; fields without one follow their type): counts and flags are summed, times in ms give
percentiles, tuples of vehicle ids are counted, exclusions are counted by reason, the stage times
give each stage's median and 99th percentile; ``PlannerStats`` reads every field that way, so a
counter added to the report is in ``planner.json`` without another line. A field's key in
``planner.json`` is its name unless its metadata names another (the names ``dsip run``'s
``metrics.json``, the campaign reports and the docs have read since before this module).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from dsip_ros.stats import latency_percentiles

if TYPE_CHECKING:
    from planner_node.config import PlannerConfig
    from planner_node.intake.confirmation import Exclusion

# the stages of a query, in order (``QueryReport.stage_ms``; planner_queries.csv has a column each)
STAGES = ("confirm", "windows", "sample", "cbs", "fallback_verify")
AGGREGATE = "aggregate"     # field metadata: how the field adds up over the queries (below) ...
KEY = "key"                 # ... and under which planner.json key, when not its own name
SUM, TIMES, COUNT, BY_REASON, BY_STAGE, NONE = "sum", "times", "count", "by_reason", "by_stage", "none"


def _per_query(default=dataclasses.MISSING, **kw):
    """A field that describes its query only (summing it over queries means nothing)."""
    return field(default=default, metadata={AGGREGATE: NONE}, **kw)


def _as(key: str, default=dataclasses.MISSING, how: str | None = None):
    """A field aggregated as its type says, under ``key`` in planner.json."""
    meta = {KEY: key} if how is None else {KEY: key, AGGREGATE: how}
    return field(default=default, metadata=meta)


@dataclass(frozen=True)
class QueryReport:
    plan_id: int = _per_query()
    step: int = _per_query()
    latency_ms: float = _as("planner_latency_ms")
    vehicles_active: int = _per_query()
    vehicles_planned: int = _as("trajectories_planned")
    excluded: tuple[Exclusion, ...] = _as("excluded_by_reason", how=BY_REASON)
    conflicts_found: int
    conflicts_resolved: int
    cbs_nodes_expanded: int
    low_level_calls: int
    fallback_ids: tuple[str, ...] = _as("fallbacks")
    fallbacks_total: int = _per_query()          # the planner's fallbacks so far, this query's included
    budget_exceeded: bool = _as("budget_exceeded_queries")
    verified_conflicts: int = _as("verified_conflicts_executed")
    unresolved_ids: tuple[str, ...] = _as("unresolved_vehicles", default=())
    follow_fallbacks: int = _as("fallbacks_follow", default=0)   # of the fallbacks: car-following profiles
    holding: int = 0                # vehicles told to hold at their stop line (booked beyond the horizon)
    window_booked: int = 0          # vehicles holding a booking
    window_rebooked: int = 0        # bookings (re)made by this query
    window_kept: int = 0            # bookings kept as they were
    window_stopping: int = 0        # booked profiles that stop at the line
    kept_trajectories: int = 0      # verified trajectories kept from the last query (shifted)
    sampled_trajectories: int = 0   # vehicles whose trajectory was (re)sampled by this query
    raw_valid_samples: int = 0      # of the sampled, raw samples within the kinematic bounds
    window_misses: int = 0          # trajectories entering or leaving a zone outside its window
    # (stage, ms) in the order of STAGES
    stage_ms: tuple[tuple[str, float], ...] = field(default=(), metadata={AGGREGATE: BY_STAGE})
    release_holds: int = 0          # vehicles planned on past the release point: SUMO would brake them hard
    close_releases: int = 0         # vehicles released at the last point although SUMO will brake them hard
    lead_on_plan: int = _as("lead_predicted_on_plan", default=0)   # lead_steps: planned from their last
    lead_straight: int = _as("lead_predicted_straight", default=0)  # trajectory's point / straight on
    # the query's CPU time in its thread (``Planner.cpu_clock``); well below ``latency_ms`` when the
    # planner waited for a CPU (other processes, or a virtual machine's host, had it)
    cpu_ms: float = _as("planner_cpu_ms", default=math.nan)

    @property
    def fallbacks(self) -> int:
        return len(self.fallback_ids)

    def to_json_dict(self) -> dict:
        """Every field as JSON: ids as lists, exclusions as {vehicle_id, reason}, the stages as a
        mapping, a time that is not finite as null; with ``fallbacks``."""
        out: dict = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "excluded":
                value = [{"vehicle_id": e.vehicle_id, "reason": e.reason} for e in value]
            elif f.name == "stage_ms":
                value = {name: float(ms) for name, ms in value}
            elif isinstance(value, tuple):
                value = list(value)
            elif isinstance(value, float) and not math.isfinite(value):
                value = None
            out[f.name] = value
        out["fallbacks"] = self.fallbacks
        return out


def aggregate_of(f: dataclasses.Field) -> str:
    """How a ``QueryReport`` field adds up over the queries: its metadata's, else by its type."""
    how = f.metadata.get(AGGREGATE)
    if how is not None:
        return how
    kind = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
    if kind.startswith("tuple"):
        return COUNT
    return TIMES if kind == "float" else SUM


# planner_queries.csv: one row per query, in this order (a report field each, the stages' times,
# and what converting and publishing the plan took)
QUERY_COLUMNS = ("plan_id", "step", "vehicles_planned", "latency_ms", "cpu_ms", *(f"{s}_ms" for s in STAGES),
                 "cbs_nodes_expanded", "conflicts_found", "fallbacks", "publish_ms")


class PlannerStats:
    """What a planner process sums over its queries (pure; the node feeds it)."""

    def __init__(self) -> None:
        self.queries = 0
        self.failed_queries = 0
        self.bad_messages = 0
        self.skipped_planning_steps = 0   # planning steps never received (realtime: newer states won)
        self._last_planning_step: int | None = None
        self._fields = dataclasses.fields(QueryReport)
        self._sums: dict[str, int] = {}
        self._times: dict[str, list[float]] = {}
        self._reasons: dict[str, Counter] = {}
        self.vehicles_planned: list[int] = []
        self.stage_ms: dict[str, list[float]] = {}
        self._query_rows: list[list[str]] = []    # planner_queries.csv rows not yet written
        self._query_header_written = False
        # set by the node: wall ms from its first states to its first plan with trajectories, and
        # whether its plans are signed
        self.first_plan_after_states_ms: float | None = None
        self.plans_signed = False

    def note_planning_step(self, step: int, every: int) -> None:
        """A planning step's states arrived: count the planning steps between it and the last one
        that never did (in realtime the planner keeps only the newest states)."""
        last = self._last_planning_step
        if last is not None and step > last:
            self.skipped_planning_steps += (step - last) // every - 1
        self._last_planning_step = step if last is None else max(last, step)

    def add(self, report: QueryReport) -> None:
        """Count one query's report (before its plan is published: a shutdown signal that arrives
        while it is being sent must not lose the query from ``planner.json``)."""
        self.queries += 1
        for f in self._fields:
            how, key, value = aggregate_of(f), f.metadata.get(KEY, f.name), getattr(report, f.name)
            if how == SUM:
                self._sums[key] = self._sums.get(key, 0) + int(value)
            elif how == COUNT:
                self._sums[key] = self._sums.get(key, 0) + len(value)
            elif how == TIMES and math.isfinite(value):         # a time not known is not counted
                self._times.setdefault(key, []).append(float(value))
            elif how == BY_REASON:
                self._reasons.setdefault(key, Counter()).update(e.reason for e in value)
            elif how == BY_STAGE:
                for name, ms in value:
                    self.stage_ms.setdefault(name, []).append(float(ms))
        self.vehicles_planned.append(report.vehicles_planned)
        d = report.to_json_dict()
        row = [*(d[c] for c in ("plan_id", "step", "vehicles_planned")), _ms(report.latency_ms),
               _ms(report.cpu_ms), *(_ms(d["stage_ms"].get(s, math.nan)) for s in STAGES),
               *(d[c] for c in ("cbs_nodes_expanded", "conflicts_found", "fallbacks")), ""]
        self._query_rows.append([str(v) for v in row])

    def total(self, key: str) -> int:
        """The sum over the queries under a planner.json key (0 before any query)."""
        return self._sums.get(key, 0)

    def note_publish_ms(self, publish_ms: float) -> None:
        """What converting and publishing the last query's plan and status took."""
        if self._query_rows:
            self._query_rows[-1][-1] = _ms(publish_ms)

    def to_json_dict(self, config: PlannerConfig) -> dict:
        latencies = self._times.get("planner_latency_ms", [])
        fallbacks, planned = self.total("fallbacks"), self.total("trajectories_planned")
        out = {
            "planner_queries": self.queries,
            **{key: self._sums.get(key, 0) for key in self._keys(SUM, COUNT)},
            **{key: latency_percentiles(self._times.get(key, [])) for key in self._keys(TIMES)},
            **{key: dict(self._reasons.get(key, {})) for key in self._keys(BY_REASON)},
            "fallbacks_stop_ladder": fallbacks - self.total("fallbacks_follow"),
            "diffusion_share": (1.0 - fallbacks / planned) if planned else None,
            # where a query's time goes: median and 99th percentile ms of each stage (STAGES)
            "planner_stage_ms_p50": {name: float(np.median(v)) for name, v in sorted(self.stage_ms.items())},
            "planner_stage_ms_p99": {name: float(np.percentile(v, 99))
                                     for name, v in sorted(self.stage_ms.items())},
            # queries that ended after query_deadline_s (0: none set), and after the planning period
            # (plan_every_steps x time_step_s): the missed cycles
            "deadline_overruns": (sum(ms > config.query_deadline_s * 1e3 for ms in latencies)
                                  if config.query_deadline_s > 0 else 0),
            "period_overruns": sum(ms > config.plan_every_steps * config.time_step_s * 1e3
                                   for ms in latencies),
            "failed_queries": self.failed_queries,
            "bad_messages": self.bad_messages,
            "skipped_planning_steps": self.skipped_planning_steps,
            "vehicles_planned_mean": float(np.mean(self.vehicles_planned)) if self.vehicles_planned else 0.0,
            "query_deadline_s": config.query_deadline_s,
            "lead_steps": config.lead_steps,
            "use_cbs": config.use_cbs,
            "first_plan_after_states_ms": self.first_plan_after_states_ms,
            "plans_signed": self.plans_signed,
        }
        return out

    def _keys(self, *hows: str) -> list[str]:
        return [f.metadata.get(KEY, f.name) for f in self._fields if aggregate_of(f) in hows]

    def write(self, out_dir: str, config: PlannerConfig) -> None:
        if not out_dir:
            return
        path = Path(out_dir) / "planner.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(self.to_json_dict(config), indent=2, sort_keys=True) + "\n")
        os.replace(tmp, path)
        self._append_query_rows(Path(out_dir) / "planner_queries.csv")

    def _append_query_rows(self, path: Path) -> None:
        """Append the rows not yet written. A planner restarted into the same ``out_dir`` goes on
        with the file its predecessor wrote (same header); any other file there is replaced."""
        header = ",".join(QUERY_COLUMNS)
        mode = "a"
        if not self._query_header_written:
            try:
                with open(path, encoding="utf-8") as f:
                    same = f.readline().rstrip("\n") == header
            except OSError:
                same = False
            mode = "a" if same else "w"
        with open(path, mode, encoding="utf-8") as f:
            if mode == "w":
                f.write(header + "\n")
            f.writelines(",".join(r) + "\n" for r in self._query_rows)
        self._query_header_written = True
        self._query_rows = []


def _ms(value: float) -> str:
    """A time in ms for planner_queries.csv: 0.1 ms resolution, empty when unknown or unbounded."""
    return f"{value:.1f}" if math.isfinite(value) else ""
