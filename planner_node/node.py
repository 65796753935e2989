"""``dsip-planner``: the roadside CBS-diffusion planner node (thin: ROS wiring around ``query.Planner``).

Subscribes to the vehicle states and the (transient-local) map; for every states message whose
``step % plan_every_steps == 0`` it runs one planning query and publishes the Plan (``plan.step`` =
that states step, stamp = its time) and a PlannerStatus. In lockstep the bridge waits for exactly
that plan, so a plan is published for every planning step even when there is nothing to plan or
the query failed (then it is empty: every executor falls back to SUMO for that period, and the
failure is logged and counted). A restarted planner resumes with the next states message (the map
is latched). Settings are ROS parameters, one per ``PlannerConfig`` field.

With ``out_dir`` set, the node writes ``out_dir/planner.json`` (atomically, every 25 queries and at
exit; ``planner_node.report.PlannerStats``): ``planner_queries``, ``fallbacks``,
``planner_latency_ms`` {p50, p95, p99, max} and every other counter of the queries' reports, which
``dsip run`` merges into ``metrics.json``; and appends one row per query to
``out_dir/planner_queries.csv`` (``report.QUERY_COLUMNS``: its latency and CPU time, each stage's
time, the time to convert and publish the plan), so a slow query can be read stage by stage.
"""

from __future__ import annotations

import sys
import time
from collections import Counter

import rclpy
from dsip_msgs.msg import IntersectionMap, Plan, PlannerStatus, VehicleStateArray
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node

from dsip_ros import conversions, qos, topics, wire
from dsip_ros import types as t
from dsip_ros.signing import PlanSigner
from planner_node.config import PlannerConfig
from planner_node.query import Planner
from planner_node.report import PlannerStats

STATS_EVERY_QUERIES = 25


class PlannerNode(Node):
    """The planner as a ROS node; ``profile_sampler`` replaces the shipped prior's sampler (tests)."""

    def __init__(self, profile_sampler=None) -> None:
        # every override is declared as given, so that a misspelt or mistyped one is an error
        # naming it (PlannerConfig.from_params) instead of being ignored or crashing the node
        super().__init__("dsip_planner", automatically_declare_parameters_from_overrides=True)
        given = {name: self.get_parameter(name).value
                 for name in self.list_parameters([], 0).names}
        # the signing key is the node's, not a planning setting (dsip_ros.signing)
        key_file = str(given.pop("signing_key_file", "") or "")
        if not self.has_parameter("signing_key_file"):
            self.declare_parameter("signing_key_file", key_file)
        self.signer = PlanSigner.from_file(key_file) if key_file else None
        self.config = PlannerConfig.from_params(given)
        for name, default in PlannerConfig.field_defaults():
            if not self.has_parameter(name):
                self.declare_parameter(name, default)
        self.stats = PlannerStats()
        # wall time from the first states message to the first published plan with trajectories:
        # how fast a (re)started planner takes over from the states alone
        self._first_states_wall_s: float | None = None
        self.first_plan_after_states_ms: float | None = None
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
        if self._first_states_wall_s is None:
            self._first_states_wall_s = time.perf_counter()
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
        # plan ids grow with the step, so a restarted planner's plans are newer than any of the
        # plans before it (executors keep the newest plan's trajectories)
        self.planner.continue_plan_ids_from(head.step // every + 1)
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
            plan_bytes = self._signed(wire.encode_plan(outcome.plan))
        except ValueError as exc:
            self.stats.failed_queries += 1
            self.get_logger().error(f"plan of step {head.step} cannot be sent: {exc}")
            self._publish_empty(head)
            return
        self.stats.add(outcome.report)
        self.plan_pub.publish(plan_bytes)
        self.status_pub.publish(self._status(head, outcome.report))
        self.stats.note_publish_ms((time.perf_counter() - t0) * 1e3)
        if self.first_plan_after_states_ms is None and outcome.plan.trajectories:
            self.first_plan_after_states_ms = (time.perf_counter() - self._first_states_wall_s) * 1e3
            print(f"PLANNER FIRST PLAN step={head.step} plan_id={outcome.plan.plan_id} "
                  f"after_first_states_ms={self.first_plan_after_states_ms:.1f} "
                  f"signed={self.signer is not None}", flush=True)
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
            self.plan_pub.publish(self._signed(wire.encode_plan(t.Plan(plan_id=0, step=head.step,
                                                                        time_s=head.time_s))))
        except ValueError as exc:     # a stamp no plan can carry (negative): the bridge logs the miss
            self.get_logger().error(f"no plan can be sent for step {head.step}: {exc}")

    def _signed(self, plan_bytes: bytes) -> bytes:
        """The plan's bytes, signed when the node has a signing key (its time counts as publish time)."""
        return self.signer.sign(plan_bytes) if self.signer is not None else plan_bytes

    def write_stats(self) -> None:
        self.stats.first_plan_after_states_ms = self.first_plan_after_states_ms
        self.stats.plans_signed = self.signer is not None
        try:
            self.stats.write(self.config.out_dir, self.config)
        except OSError as exc:
            self.get_logger().error(f"cannot write {self.config.out_dir}/planner.json: {exc}")


def main(args: list[str] | None = None) -> int:
    try:
        rclpy.init(args=args)
    except RuntimeError as exc:    # rclpy's RCLError: e.g. a -p rule it cannot parse
        print(f"dsip-planner: cannot start: {exc} (parameters are --ros-args -p NAME:=VALUE)",
              file=sys.stderr)
        return 2
    try:
        node = PlannerNode()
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
