"""``dsip-bridge``: the node that owns the SUMO simulation and the clock.

Per step k: apply the commands for step k (answers to the states of step k-1),
``session.step()``, publish /clock and the VehicleStateArray of step k, feed the metrics, then
(lockstep) wait for what step k needs (``sim_bridge.lockstep``) or (realtime) let the wall clock
run to the next tick. The map is published once, transient-local. At the end (or on Ctrl-C /
SIGTERM) ``DIR/metrics.json`` and ``DIR/timeseries.csv`` are written. Progress goes to stdout as
``PROGRESS {json}`` lines, which the launcher turns into a progress bar.
"""

from __future__ import annotations

import csv
import json
import sys
import time
from collections import Counter
from dataclasses import fields
from pathlib import Path

from dsip_ros import wire
from dsip_ros.config import BridgeConfig, ScenarioChoice, bridge_param_values, without_standard_params
from dsip_ros.stats import latency_percentiles
from dsip_ros.types import MODE_SUMO, VehicleCommand
from sim_bridge.lockstep import StepTracker, needs_plan, plan_header_from_cdr

EXIT_STARTUP_FAILED = 3


class BridgeStartupError(RuntimeError):
    """The deployment did not come together before ``startup_timeout_s``."""


def _default_values() -> dict:
    return bridge_param_values(BridgeConfig(scenario=ScenarioChoice(), out_dir=Path("runs/latest")))


def build_bridge_node(sumo=None):
    """Create the bridge node (rclpy initialised). ``sumo``: the libsumo module (default: import it)."""
    from dsip_msgs.msg import IntersectionMap, PlannerStatus, VehicleCommandArray, VehicleStateArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rosgraph_msgs.msg import Clock

    from dsip_ros import conversions, qos, topics
    from sim_bridge.metrics import MetricsCollector
    from sim_bridge.scenario import ScenarioSpec, generate_scenario
    from sim_bridge.session import SumoSession

    class BridgeNode(Node):
        def __init__(self) -> None:
            # every override is declared as given, so that a misspelt or mistyped one is an error
            # naming it (BridgeConfig.from_mapping), not ignored or a traceback
            super().__init__("dsip_bridge", automatically_declare_parameters_from_overrides=True)
            given = without_standard_params({name: self.get_parameter(name).value
                                             for name in self.list_parameters([], 0).names})
            self.config = BridgeConfig.from_mapping({**_default_values(), **given})
            for name, default in _default_values().items():
                if not self.has_parameter(name):
                    self.declare_parameter(name, default)
            c = self.config
            s = c.scenario
            self.spec = ScenarioSpec.from_layout(
                s.layout, density=s.density, seed=s.seed, duration_s=float(s.duration_s),
                controller=s.controller, demand_scale=s.demand_scale, demand_scaling=s.demand_reading,
            )
            self.get_logger().info(f"scenario {s.label()}: generating/loading the network")
            self.files = generate_scenario(self.spec)
            self.session = SumoSession(self.files, sumo=sumo, output_dir=c.out_dir / "sumo")
            self._states_pub = self.create_publisher(VehicleStateArray, topics.VEHICLE_STATES, qos.STATES_QOS)
            self._clock_pub = self.create_publisher(Clock, topics.CLOCK, qos.CLOCK_QOS)
            self._map_pub = self.create_publisher(IntersectionMap, topics.MAP, qos.MAP_QOS)
            # the per-step messages go through the fast CDR codec (dsip_ros.wire): raw bytes
            self._cmd_sub = self.create_subscription(
                VehicleCommandArray, topics.COMMANDS, self._on_commands, qos.COMMANDS_QOS, raw=True
            )
            self._plan_sub = None
            if s.planner_driven:
                from dsip_msgs.msg import Plan

                self._plan_sub = self.create_subscription(Plan, topics.PLAN, self._on_plan,
                                                          qos.PLAN_READER_QOS, raw=True)
                self.create_subscription(PlannerStatus, topics.PLANNER_STATUS, self._on_status,
                                         qos.STATUS_QOS)
            self.tracker = StepTracker(c.executor_hosts)
            self.rejections: Counter = Counter()
            self.commands_applied = 0
            self.commands_rejected_log = 0
            self.vehicles_released = 0
            self.bad_messages = 0
            self.planner_latency_ms: list[float] = []
            self.planner_fallbacks = 0
            self.planner_queries = 0
            self._plan_steps: set[int] = set()
            self._status_steps: set[int] = set()
            self.wait_wall_s = 0.0
            self.completed = False
            self.started_wall_s: float | None = None
            self.metrics = None
            self._executor = SingleThreadedExecutor()
            self._executor.add_node(self)
            self._closed = False
            self._close_warnings_counted = False

        # --- inputs -------------------------------------------------------------------------
        def _on_commands(self, data: bytes) -> None:
            try:
                batch = wire.decode_commands(data)
            except wire.WireError as exc:  # a malformed message must never stop the simulation
                self.bad_messages += 1
                self.get_logger().warning(f"unreadable command array: {exc}")
                return
            self.tracker.on_commands(batch.step, batch.host_id, batch.commands)

        def _on_plan(self, data: bytes) -> None:
            try:
                _, step = plan_header_from_cdr(data)
            except ValueError as exc:
                self.bad_messages += 1
                self.get_logger().warning(f"unreadable plan: {exc}")
                return
            self._plan_steps.add(step)
            self.tracker.on_plan(step)

        def _on_status(self, msg) -> None:
            step = int(msg.step)
            if step in self._status_steps:
                return
            self._status_steps.add(step)
            self.planner_queries += 1
            self.planner_latency_ms.append(float(msg.query_latency_ms))
            self.planner_fallbacks += int(msg.fallbacks)

        def _drain_statuses(self, timeout_s: float = 1.0) -> None:
            """Statuses travel beside their plans: collect the ones still in flight at the end."""
            deadline = time.monotonic() + timeout_s
            while not self._plan_steps <= self._status_steps and time.monotonic() < deadline:
                self._executor.spin_once(timeout_sec=0.02)

        # --- start-up -----------------------------------------------------------------------
        def start(self) -> None:
            self.session.start()
            imap = self.session.intersection_map()
            self._map_pub.publish(conversions.map_to_msg(imap))
            # the launcher starts the other nodes after this line, so that every topic has its
            # publisher before any subscriber (a recorder then sees the map as transient-local)
            print(f"BRIDGE MAP PUBLISHED lanes={len(imap.lanes)}", flush=True)
            self.metrics = MetricsCollector.for_session(self.session)
            self._wait_for_peers()

        def _peers(self) -> tuple[int, int, int]:
            plans = self._plan_sub.get_publisher_count() if self._plan_sub is not None else 0
            return (self._states_pub.get_subscription_count(), self._cmd_sub.get_publisher_count(), plans)

        def _wait_for_peers(self) -> None:
            c = self.config
            need = (c.expected_subscribers, c.executor_hosts, 1 if c.scenario.planner_driven else 0)
            deadline = time.monotonic() + c.startup_timeout_s
            while True:
                have = self._peers()
                if all(h >= n for h, n in zip(have, need, strict=True)):
                    break
                if time.monotonic() > deadline:
                    raise BridgeStartupError(
                        f"after {c.startup_timeout_s:.0f} s the bridge sees {have[0]}/{need[0]} state "
                        f"subscribers, {have[1]}/{need[1]} command publishers and {have[2]}/{need[2]} "
                        "plan publishers: a node did not start or cannot reach this DDS domain"
                    )
                self._executor.spin_once(timeout_sec=0.05)
            settle_end = time.monotonic() + c.settle_s
            while time.monotonic() < settle_end:
                self._executor.spin_once(timeout_sec=0.05)
            print(f"BRIDGE READY peers={self._peers()}", flush=True)

        # --- the loop -----------------------------------------------------------------------
        def run(self) -> None:
            import rclpy

            c = self.config
            s = c.scenario
            n_steps = s.num_steps
            realtime_period_s = self.spec.step_length_s / c.realtime_factor
            self.started_wall_s = time.monotonic()
            next_tick = self.started_wall_s
            next_progress = 0.0
            outcome = None
            for _ in range(n_steps):
                if not rclpy.ok():
                    return
                if outcome is not None:
                    self._apply(outcome)
                result = self.session.step()
                snap = result.snapshot
                self.metrics.update(snap, result.departed_ids, result.arrived_ids, result.pending_ids,
                                    result.sumo_warnings)
                self.tracker.begin(
                    snap.step + 1, (v.id for v in snap.vehicles),
                    snap.step if needs_plan(snap.step, s.planner_driven) else None,
                )
                # states first: the hosts start working on them while /clock goes out
                self._states_pub.publish(wire.encode_states(snap))
                self._clock_pub.publish(Clock(clock=conversions.time_to_msg(snap.time_s)))
                t0 = time.monotonic()
                if c.sync == "lockstep":
                    deadline = t0 + c.lockstep_timeout_s
                    while not self.tracker.complete():
                        remaining = deadline - time.monotonic()
                        if remaining <= 0 or not rclpy.ok():
                            break
                        self._executor.spin_once(timeout_sec=remaining)
                    timed_out = not self.tracker.complete()
                else:
                    next_tick += realtime_period_s
                    while rclpy.ok():
                        remaining = next_tick - time.monotonic()
                        if remaining <= 0:
                            break
                        self._executor.spin_once(timeout_sec=remaining)
                    timed_out = False
                self.wait_wall_s += time.monotonic() - t0
                outcome = self.tracker.finish(timed_out)
                if c.sync == "lockstep" and not outcome.complete:
                    self._log_miss(outcome)
                if snap.time_s + 1e-9 >= next_progress:
                    self._progress(snap.time_s, len(snap.vehicles))
                    next_progress += c.progress_interval_s
            if s.planner_driven:
                self._drain_statuses()
            self.completed = True
            self.flush_publishers()

        def flush_publishers(self, timeout_s: float = 5.0) -> None:
            """Wait until every reliable reader (e.g. a slower recorder) acknowledged what was sent."""
            from rclpy.duration import Duration

            for pub in (self._states_pub, self._clock_pub, self._map_pub):
                try:
                    if not pub.wait_for_all_acked(Duration(seconds=timeout_s)):
                        self.get_logger().warning(f"{pub.topic_name}: not every reader acknowledged the "
                                                  f"last messages within {timeout_s} s")
                except Exception as exc:  # shutting down: nothing more to do
                    self.get_logger().warning(f"{pub.topic_name}: could not wait for acknowledgements: {exc}")

        def _apply(self, outcome) -> None:
            for cmd in outcome.commands:
                res = self.session.apply_command(cmd)
                if res.accepted:
                    self.commands_applied += 1
                else:
                    self.rejections[res.reason] += 1
                    if self.commands_rejected_log < 50:
                        self.commands_rejected_log += 1
                        self.get_logger().warning(
                            f"step {outcome.step}: command for {cmd.vehicle_id!r} rejected ({res.reason})"
                            + (f": {res.detail}" if getattr(res, "detail", "") else "")
                        )
            for vid in outcome.released_vehicles:
                res = self.session.apply_command(
                    VehicleCommand(vehicle_id=vid, step=outcome.step, mode=MODE_SUMO, reason="no_command")
                )
                self.vehicles_released += int(res.accepted)

        def _log_miss(self, outcome) -> None:
            parts = [f"the commands of {h} (its vehicles {', '.join(owned) or 'none'})"
                     for h, owned in outcome.missing_by_host]
            if outcome.plan_missing:
                parts.append(f"the plan of step {outcome.step - 1}")
            released = ", ".join(outcome.released_vehicles) or "none"
            self.get_logger().warning(
                f"lockstep miss for step {outcome.step} after {self.config.lockstep_timeout_s} s: missing "
                f"{'; '.join(parts)}; vehicles falling back to SUMO for this step: {released}"
            )

        def _progress(self, time_s: float, active: int) -> None:
            wall = time.monotonic() - (self.started_wall_s or time.monotonic())
            rtf = time_s / wall if wall > 0 else 0.0
            line = {"t": round(time_s, 3), "duration": self.config.scenario.duration_s, "active": active,
                    "wall": round(wall, 3), "rtf": round(rtf, 3)}
            print("PROGRESS " + json.dumps(line), flush=True)

        # --- the end ------------------------------------------------------------------------
        def write_outputs(self) -> dict | None:
            if self.metrics is None:
                return None
            c = self.config
            wall = time.monotonic() - self.started_wall_s if self.started_wall_s else 0.0
            # the run is over: SUMO closes here, which writes its last buffered block of warnings
            self.close()
            if not self._close_warnings_counted:
                self._close_warnings_counted = True
                self.metrics.add_sumo_warnings(self.session.warnings_at_close.emergency_braking)
            data = dict(self.metrics.result().with_wall_time(wall).to_json_dict())
            data["completed"] = self.completed
            data["sync"] = c.sync
            data["executor_hosts"] = c.executor_hosts
            data["commands_applied"] = self.commands_applied
            data["command_rejections"] = dict(sorted(self.rejections.items()))
            data["command_rejections_total"] = sum(self.rejections.values())
            data["vehicles_released_no_command"] = self.vehicles_released
            data["bad_messages"] = self.bad_messages
            data["lockstep"] = self.tracker.stats.to_json_dict()
            data["lockstep_wait_wall_s"] = self.wait_wall_s
            if c.scenario.planner_driven:
                data["planner_queries"] = self.planner_queries
                data["fallbacks"] = self.planner_fallbacks
                data["planner_latency_ms"] = latency_percentiles(self.planner_latency_ms)
            out = c.out_dir
            out.mkdir(parents=True, exist_ok=True)
            tmp = out / "metrics.json.tmp"
            tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
            tmp.replace(out / "metrics.json")
            rows = list(self.metrics.timeseries_rows())
            with open(out / "timeseries.csv", "w", newline="") as fh:
                if rows:
                    first = rows[0]
                    keys = list(first.keys()) if isinstance(first, dict) else [f.name for f in fields(first)]
                    w = csv.writer(fh)
                    w.writerow(keys)
                    for r in rows:
                        w.writerow([r[k] if isinstance(r, dict) else getattr(r, k) for k in keys])
            return data

        def close(self) -> None:
            if self._closed:
                return
            self._closed = True
            self.session.close()

    return BridgeNode()


def main(args: list[str] | None = None) -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = build_bridge_node()
        node.start()
        node.run()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BridgeStartupError as exc:
        print(f"dsip-bridge: {exc}", file=sys.stderr, flush=True)
        code = EXIT_STARTUP_FAILED
    except ValueError as exc:   # bad parameters
        print(f"dsip-bridge: {exc}", file=sys.stderr, flush=True)
        code = 2
    finally:
        if node is not None:
            try:
                data = node.write_outputs()
                if data is not None:
                    print(f"BRIDGE DONE completed={data['completed']} out={node.config.out_dir}", flush=True)
            finally:
                node.close()
                node.destroy_node()
        rclpy.try_shutdown()
    if code:
        raise SystemExit(code)


if __name__ == "__main__":
    main()
