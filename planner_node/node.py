"""``dsip-planner``: the roadside CBS-diffusion planner node (thin: ROS wiring around ``query.Planner``).

Subscribes to the vehicle states and the (transient-local) map; for every states message whose
``step % plan_every_steps == 0`` it runs one planning query and publishes the Plan (``plan.step`` =
that states step, stamp = its time) and a PlannerStatus. In lockstep the bridge waits for exactly
that plan, so a plan is published for every planning step even when there is nothing to plan or
the query failed (then it is empty: every executor falls back to SUMO for that period, and the
failure is logged and counted). A restarted planner resumes with the next states message (the map
is latched). Settings are ROS parameters, one per ``PlannerConfig`` field.

With ``out_dir`` set, the node writes ``out_dir/planner.json`` (atomically, every 25 queries and at
exit): ``planner_queries``, ``fallbacks``, ``planner_latency_ms`` {p50, p95, p99, max} and more,
which ``dsip run`` merges into ``metrics.json``; and appends one row per query to
``out_dir/planner_queries.csv`` (``QUERY_COLUMNS``: its latency and CPU time, each stage's time,
the time to convert and publish the plan), so a slow query can be read stage by stage.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

from dsip_ros.stats import latency_percentiles
from planner_node.config import PlannerConfig

STATS_EVERY_QUERIES = 25
STAGES = ("confirm", "windows", "sample", "cbs", "fallback_verify")     # query.Planner's stage names
# planner_queries.csv: one row per query, in this order
QUERY_COLUMNS = ("plan_id", "step", "vehicles_planned", "latency_ms", "cpu_ms", *(f"{s}_ms" for s in STAGES),
                 "cbs_nodes_expanded", "conflicts_found", "fallbacks", "publish_ms")


class PlannerStats:
    """Counters of a planner process (pure; the node feeds it)."""

    def __init__(self) -> None:
        self.latencies_ms: list[float] = []
        self.fallbacks = 0
        self.follow_fallbacks = 0
        self.trajectories = 0
        self.queries = 0
        self.failed_queries = 0
        self.conflicts_found = 0
        self.conflicts_resolved = 0
        self.unresolved = 0
        self.budget_exceeded = 0
        self.release_holds = 0
        self.close_releases = 0
        self.lead_on_plan = 0       # lead_steps: vehicle-queries planned from their trajectory's point
        self.lead_straight = 0      # ... and from a straight-on prediction
        self.skipped_planning_steps = 0   # planning steps never received (realtime: newer states won)
        self._last_planning_step: int | None = None
        self.verified_conflicts = 0
        self.excluded = Counter()
        self.vehicles_planned: list[int] = []
        self.bad_messages = 0
        self.stage_ms: dict[str, list[float]] = {}
        self._query_rows: list[list[str]] = []    # planner_queries.csv rows not yet written
        self._query_header_written = False

    def note_planning_step(self, step: int, every: int) -> None:
        """A planning step's states arrived: count the planning steps between it and the last one
        that never did (in realtime the planner keeps only the newest states)."""
        last = self._last_planning_step
        if last is not None and step > last:
            self.skipped_planning_steps += (step - last) // every - 1
        self._last_planning_step = step if last is None else max(last, step)

    def add(self, report) -> None:
        """Count one query's report (before its plan is published: a shutdown signal that arrives
        while it is being sent must not lose the query from ``planner.json``)."""
        self.queries += 1
        self.latencies_ms.append(report.latency_ms)
        self.fallbacks += report.fallbacks
        self.follow_fallbacks += report.follow_fallbacks
        self.trajectories += report.vehicles_planned
        self.conflicts_found += report.conflicts_found
        self.conflicts_resolved += report.conflicts_resolved
        self.unresolved += len(report.unresolved_ids)
        self.budget_exceeded += int(report.budget_exceeded)
        self.release_holds += report.release_holds
        self.close_releases += report.close_releases
        self.lead_on_plan += report.lead_on_plan
        self.lead_straight += report.lead_straight
        self.verified_conflicts += report.verified_conflicts
        self.vehicles_planned.append(report.vehicles_planned)
        for e in report.excluded:
            self.excluded[e.reason] += 1
        for name, ms in report.stage_ms:
            self.stage_ms.setdefault(name, []).append(float(ms))
        stages = dict(report.stage_ms)
        row = (report.plan_id, report.step, report.vehicles_planned, _ms(report.latency_ms),
               _ms(report.cpu_ms), *(_ms(stages.get(s, math.nan)) for s in STAGES),
               report.cbs_nodes_expanded, report.conflicts_found, report.fallbacks, "")
        self._query_rows.append([str(v) for v in row])

    def note_publish_ms(self, publish_ms: float) -> None:
        """What converting and publishing the last query's plan and status took."""
        if self._query_rows:
            self._query_rows[-1][-1] = _ms(publish_ms)

    def to_json_dict(self, config: PlannerConfig) -> dict:
        return {
            "planner_queries": self.queries,
            "fallbacks": self.fallbacks,
            "fallbacks_follow": self.follow_fallbacks,
            "fallbacks_stop_ladder": self.fallbacks - self.follow_fallbacks,
            "trajectories_planned": self.trajectories,
            "diffusion_share": (1.0 - self.fallbacks / self.trajectories) if self.trajectories else None,
            "planner_latency_ms": latency_percentiles(self.latencies_ms),
            # where a query's time goes: median ms of each stage (STAGES)
            "planner_stage_ms_p50": {name: float(np.median(v)) for name, v in sorted(self.stage_ms.items())},
            "planner_stage_ms_p99": {name: float(np.percentile(v, 99))
                                     for name, v in sorted(self.stage_ms.items())},
            # queries that ended after query_deadline_s (0: none set), and after the planning period
            # (plan_every_steps x time_step_s): the missed cycles
            "deadline_overruns": (sum(ms > config.query_deadline_s * 1e3 for ms in self.latencies_ms)
                                  if config.query_deadline_s > 0 else 0),
            "period_overruns": sum(ms > config.plan_every_steps * config.time_step_s * 1e3
                                   for ms in self.latencies_ms),
            "failed_queries": self.failed_queries,
            "conflicts_found": self.conflicts_found,
            "conflicts_resolved": self.conflicts_resolved,
            "unresolved_vehicles": self.unresolved,
            "verified_conflicts_executed": self.verified_conflicts,
            "budget_exceeded_queries": self.budget_exceeded,
            "query_deadline_s": config.query_deadline_s,
            # the handover to SUMO (planner_node.handover): vehicle-queries planned on past the release
            # point because SUMO would have braked them hard, and releases made anyway at the last point
            "release_holds": self.release_holds,
            "close_releases": self.close_releases,
            "lead_steps": config.lead_steps,
            "skipped_planning_steps": self.skipped_planning_steps,
            "lead_predicted_on_plan": self.lead_on_plan,
            "lead_predicted_straight": self.lead_straight,
            "excluded_by_reason": dict(self.excluded),
            "bad_messages": self.bad_messages,
            "vehicles_planned_mean": float(np.mean(self.vehicles_planned)) if self.vehicles_planned else 0.0,
            "use_cbs": config.use_cbs,
        }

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


def make_node(profile_sampler=None):
    import rclpy.node
    from dsip_msgs.msg import IntersectionMap, Plan, PlannerStatus, VehicleStateArray

    from dsip_ros import conversions, qos, topics, wire
    from dsip_ros import types as t
    from planner_node.query import Planner

    class PlannerNode(rclpy.node.Node):
        def __init__(self) -> None:
            # every override is declared as given, so that a misspelt or mistyped one is an error
            # naming it (PlannerConfig.from_params) instead of being ignored or crashing the node
            super().__init__("dsip_planner", automatically_declare_parameters_from_overrides=True)
            given = {name: self.get_parameter(name).value
                     for name in self.list_parameters([], 0).names}
            self.config = PlannerConfig.from_params(given)
            for name, default in PlannerConfig.field_defaults():
                if not self.has_parameter(name):
                    self.declare_parameter(name, default)
            self.stats = PlannerStats()
            self.planner = Planner(self.config, profile_sampler=profile_sampler)
            self.plan_pub = self.create_publisher(Plan, topics.PLAN, qos.PLAN_QOS)
            self.status_pub = self.create_publisher(PlannerStatus, topics.PLANNER_STATUS, qos.STATUS_QOS)
            self.create_subscription(IntersectionMap, topics.MAP, self.on_map, qos.MAP_QOS)
            # subscribe to states last: the bridge starts stepping once this subscription matches
            states_qos = qos.LATEST_STATES_QOS if self.config.lead_steps > 0 else qos.STATES_QOS
            self.create_subscription(VehicleStateArray, topics.VEHICLE_STATES, self.on_states, states_qos,
                                     raw=True)
            self.get_logger().info(
                f"planner ready: use_cbs={self.config.use_cbs} "
                f"horizon={self.config.horizon_points}x{self.config.time_step_s}s "
                f"budget={self.config.cbs_budget_s}s deadline={self.config.query_deadline_s}s"
            )

        def on_map(self, msg) -> None:
            try:
                self.planner.set_map(conversions.map_from_msg(msg))
            except (ValueError, KeyError) as exc:
                self.stats.bad_messages += 1
                self.get_logger().error(f"rejected map message: {exc}")
                return
            self.get_logger().info(f"map {msg.network_id!r}: {len(msg.lanes)} lanes")

        def on_states(self, data: bytes) -> None:
            # raw CDR (dsip_ros.wire): the header first, so the steps the planner does not use
            # (two of every four with plan_every_steps 4) cost no decoding
            try:
                head = wire.decode_states_header(data)
            except wire.WireError as exc:
                self.stats.bad_messages += 1
                self.get_logger().error(f"unreadable states message: {exc}")
                return
            every = self.config.plan_every_steps
            before, planning = (head.step + 1) % every == 0, head.step % every == 0
            if not (before or planning):
                return
            if planning:
                self.stats.note_planning_step(head.step, every)
            try:
                snapshot = wire.decode_states(data)
            except (ValueError, TypeError) as exc:     # WireError is a ValueError
                self.stats.bad_messages += 1
                self.get_logger().error(f"rejected states message of step {head.step}: {exc}")
                if planning:
                    self._publish_empty(head)
                return
            if before:
                # the step before a planning step: positions for displacement speeds (eq. 23)
                self.planner.note_positions(snapshot.step, {v.id: (v.x_m, v.y_m) for v in snapshot.vehicles})
            if not planning:
                return
            if self.planner.index is None:
                self.get_logger().warning(f"no map yet at step {head.step}: publishing an empty plan",
                                          throttle_duration_sec=5.0)
                self._publish_empty(head)
                return
            try:
                outcome = self.planner.plan(snapshot)
            except Exception as exc:   # a failing query must not stop the planner: log, count, go on
                self.stats.failed_queries += 1
                self.get_logger().error(f"planning query at step {head.step} failed: {exc!r}")
                self._publish_empty(head)
                return
            t0 = time.perf_counter()
            try:
                # the CDR bytes directly (dsip_ros.wire): 5 ms against rclpy's 100-300 ms for a
                # plan of 410 trajectories
                plan_bytes = wire.encode_plan(outcome.plan)
            except ValueError as exc:
                self.stats.failed_queries += 1
                self.get_logger().error(f"plan of step {head.step} cannot be sent: {exc}")
                self._publish_empty(head)
                return
            self.stats.add(outcome.report)
            self.plan_pub.publish(plan_bytes)
            self.status_pub.publish(self._status(head, outcome.report))
            self.stats.note_publish_ms((time.perf_counter() - t0) * 1e3)
            if outcome.report.excluded:
                reasons = Counter(e.reason for e in outcome.report.excluded)
                self.get_logger().warning(
                    f"step {head.step}: excluded {dict(reasons)} "
                    f"({', '.join(e.vehicle_id for e in outcome.report.excluded[:5])})",
                    throttle_duration_sec=2.0,
                )
            if outcome.report.unresolved_ids:
                self.get_logger().warning(f"step {head.step}: unresolved {outcome.report.unresolved_ids}")
            if self.stats.queries % STATS_EVERY_QUERIES == 0:
                self.write_stats()

        def _status(self, head, report):
            st = PlannerStatus(
                plan_id=report.plan_id, step=report.step, query_latency_ms=float(report.latency_ms),
                vehicles_active=report.vehicles_active, vehicles_planned=report.vehicles_planned,
                vehicles_excluded=len(report.excluded), conflicts_found=report.conflicts_found,
                conflicts_resolved=report.conflicts_resolved, cbs_nodes_expanded=report.cbs_nodes_expanded,
                fallbacks=report.fallbacks, fallbacks_total=report.fallbacks_total,
                budget_exceeded=report.budget_exceeded,
                excluded_ids=[e.vehicle_id for e in report.excluded], fallback_ids=list(report.fallback_ids),
            )
            st.header.stamp = conversions.time_to_msg(head.time_s)      # the states' stamp and frame
            st.header.frame_id = "map"
            return st

        def _publish_empty(self, head) -> None:
            """The plan of a planning step that has none (the lockstep bridge waits for one)."""
            try:
                self.plan_pub.publish(wire.encode_plan(t.Plan(plan_id=0, step=head.step, time_s=head.time_s)))
            except ValueError as exc:     # a stamp no plan can carry (negative): the bridge logs the miss
                self.get_logger().error(f"no plan can be sent for step {head.step}: {exc}")

        def write_stats(self) -> None:
            try:
                self.stats.write(self.config.out_dir, self.config)
            except OSError as exc:
                self.get_logger().error(f"cannot write {self.config.out_dir}/planner.json: {exc}")

    return PlannerNode()


def main(args: list[str] | None = None) -> int:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    try:
        rclpy.init(args=args)
    except RuntimeError as exc:    # rclpy's RCLError: e.g. a -p rule it cannot parse
        print(f"dsip-planner: cannot start: {exc} (parameters are --ros-args -p NAME:=VALUE)",
              file=sys.stderr)
        return 2
    try:
        node = make_node()
    except (ValueError, RuntimeError, OSError) as exc:
        print(f"dsip-planner: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    from dsip_ros.heap import freeze_startup_heap

    frozen = freeze_startup_heap()     # no full collection of the start-up heap inside a query
    node.get_logger().debug(f"{frozen} start-up objects frozen out of full garbage collections")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        while rclpy.ok():
            executor.spin_once()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.write_stats()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
