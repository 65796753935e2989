"""``dsip-executor-host``: one process hosting an rclpy node per active vehicle it owns.

Design (see docs/deployment.md):
- The host owns vehicles by a stable hash of their id (``vehicle_agents.assignment``), the same
  function the bridge uses to know whose commands to wait for.
- ONE host node (``executor_host_<i>``) holds the DDS endpoints: it subscribes once to the states,
  the plans and the map, and publishes ONE VehicleCommandArray per step with every owned vehicle's
  command (MODE_SUMO included), so the bridge can tell "host answered" from "host missed".
- Each active vehicle gets its own rclpy node, named after it, created when the vehicle first
  appears in the states and destroyed when it leaves. A vehicle node owns only its executor state
  and two read-only local parameters (``vehicle_id``, ``host_index``); it has no publishers,
  subscriptions, parameter services or rosout, is never spun, and ignores the process's global
  arguments (so ``use_sim_time`` does not give it a /clock subscription). It is therefore visible in
  the ROS graph (``get_node_names``) but adds no DDS endpoints: 350 vehicles and ~10 arrivals per
  second cost only the graph-info updates of the one participant, not 350 x endpoint discovery.
- The states of step k are answered by commands stamped ``step = k + 1`` (the step they are
  executed in) targeting the simulation time of step k + 1.
- lockstep: at a planning step (``k % 4 == 0``, planner-driven controllers) the host waits for
  the plan made from the states of step k before answering (at most ``plan_wait_s`` wall
  seconds, then it answers with the trajectories it has); other steps are answered at once from
  the latest trajectories. realtime: every states message is answered at once from the latest trajectories.
"""

from __future__ import annotations

import json
import sys
import time
from collections import Counter
from dataclasses import dataclass, fields

from dsip_ros import wire
from dsip_ros.config import HostConfig
from dsip_ros.faults import FaultLink, LinkFault, parse_fault
from dsip_ros.signing import PlanVerifier, VerifierConfig
from dsip_ros.types import MODE_SUMO
from sim_bridge.lockstep import needs_plan, plan_header_from_cdr
from vehicle_agents.assignment import host_for_vehicle, host_id, vehicle_node_name
from vehicle_agents.degradation import MRM_REASONS, DegradationConfig, JunctionArea
from vehicle_agents.executor import (
    REASON_CONTROLLER,
    Bounds,
    HostManoeuvre,
    SwitchConfig,
    VehicleExecutor,
    degraded_commands,
    late_switch_refusal,
    reason_key,
)


@dataclass
class _Pending:
    step: int
    time_s: float
    step_length_s: float
    headings: dict[str, float]
    since_wall_s: float


class HostStats:
    """Counters of one executor host (mutable accumulator)."""

    def __init__(self) -> None:
        self.steps_answered = 0
        self.commands = 0
        self.trajectory_commands = 0
        self.fallbacks: Counter = Counter()
        self.nodes_created = 0
        self.nodes_destroyed = 0
        self.max_active = 0
        self.plans_received = 0
        self.trajectories_rejected = 0
        self.trajectories_withdrawn = 0   # older trajectories dropped because a newer plan left them out
        # trajectories taken on more than a step after their start: the plan came late (realtime)
        self.late_switches = 0
        # late plans refused because they would make a vehicle jump (executor.late_switch_refusal)
        self.late_plans_refused = 0
        self.plan_waits_timed_out = 0
        self.steps_skipped = 0
        self.bad_messages = 0
        self.node_create_s = 0.0
        self.node_destroy_s = 0.0
        self.plan_rejections: Counter = Counter()    # plans refused by the verifier, by reason
        self.verify_s = 0.0
        self.plans_verified = 0
        self.degraded_steps = 0                      # steps answered without a fresh verified plan
        self.degraded: Counter = Counter()           # MODE_TRAJECTORY commands of a degraded host, by reason
        self.degraded_by_vehicle: dict[str, Counter] = {}
        self.link: dict | None = None                # the plan link fault's counters

    def note_degraded(self, vehicle_id: str, reason: str) -> None:
        self.degraded[reason] += 1
        self.degraded_by_vehicle.setdefault(vehicle_id, Counter())[reason] += 1

    def degradation_json(self) -> dict:
        vehicles: Counter = Counter()
        for counts in self.degraded_by_vehicle.values():
            for reason in counts:
                vehicles[reason] += 1
        mrm = sum(1 for counts in self.degraded_by_vehicle.values() if any(r in counts for r in MRM_REASONS))
        return {
            "degraded_steps": self.degraded_steps,
            "commands": dict(sorted(self.degraded.items())),
            "vehicles": dict(sorted(vehicles.items())),
            "vehicles_degraded": len(self.degraded_by_vehicle), "vehicles_mrm": mrm,
            "per_vehicle": {vid: dict(sorted(c.items()))
                            for vid, c in sorted(self.degraded_by_vehicle.items())},
        }

    def to_json_dict(self) -> dict:
        return {
            "steps_answered": self.steps_answered, "commands": self.commands,
            "trajectory_commands": self.trajectory_commands,
            "fallbacks": dict(sorted(self.fallbacks.items())),
            "nodes_created": self.nodes_created, "nodes_destroyed": self.nodes_destroyed,
            "max_active_vehicles": self.max_active, "plans_received": self.plans_received,
            "trajectories_rejected": self.trajectories_rejected,
            "trajectories_withdrawn": self.trajectories_withdrawn, "late_switches": self.late_switches,
            "late_plans_refused": self.late_plans_refused,
            "plan_waits_timed_out": self.plan_waits_timed_out, "steps_skipped": self.steps_skipped,
            "bad_messages": self.bad_messages,
            "node_create_ms_mean": 1000 * self.node_create_s / max(self.nodes_created, 1),
            "node_destroy_ms_mean": 1000 * self.node_destroy_s / max(self.nodes_destroyed, 1),
            "plan_rejections": dict(sorted(self.plan_rejections.items())),
            "plans_verified": self.plans_verified,
            "verify_ms_mean": 1000 * self.verify_s
            / max(self.plans_verified + sum(self.plan_rejections.values()), 1),
            "degradation": self.degradation_json(),
            "plan_link_fault": self.link,
        }


def _declare_config(node, cls, defaults) -> dict:
    values = {}
    for f in fields(cls):
        default = getattr(defaults, f.name)
        values[f.name] = node.declare_parameter(f.name, default).value
    return values


def build_host_node(config_overrides: HostConfig | None = None):
    """Create the host node (rclpy must be initialised). Imported lazily: rclpy stays out of the core."""
    from dsip_msgs.msg import IntersectionMap, Plan, VehicleCommandArray, VehicleStateArray
    from rclpy.clock import Clock, ClockType
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from dsip_ros import qos, topics

    class _Host(Node):
        def __init__(self, cfg: HostConfig) -> None:
            super().__init__(host_id(cfg.host_index))
            self.config = HostConfig(**_declare_config(self, HostConfig, cfg))
            c = self.config
            self.stats = HostStats()
            self._executors: dict[str, VehicleExecutor] = {}
            self._nodes: dict[str, Node] = {}
            self._owner_cache: dict[str, bool] = {}
            self._bounds: Bounds | None = None
            self._pending: _Pending | None = None
            self._plans: dict[int, bytes] = {}         # received (CDR), not yet applied, by step
            self._last_step: int | None = None
            self._now_s: float | None = None           # simulation time of the latest states
            self._newest_plan_s: float | None = None   # stamp of the newest plan taken on (with trajectories)
            self._step_length_s = 0.1                  # of the latest states
            self._junction: JunctionArea | None = None
            self._degradation = DegradationConfig()
            self._manoeuvre = HostManoeuvre()
            self._switch = SwitchConfig()
            self._verifier: PlanVerifier | None = None
            if c.planner_driven and c.verify_key_file:
                # a bad key file stops the host at start-up (KeyFileError), never mid-run
                self._verifier = PlanVerifier.from_file(c.verify_key_file,
                                                        VerifierConfig(max_age_s=c.max_plan_age_s))
            self._link: FaultLink | None = None
            for spec in c.faults:
                fault = parse_fault(spec)
                if isinstance(fault, LinkFault) and fault.boundary == "plan@executor":
                    self._link = FaultLink(fault)
                    self.get_logger().warning(f"fault injected on this host's plan subscription: {spec}")
            self._pub = self.create_publisher(VehicleCommandArray, topics.COMMANDS, qos.COMMANDS_QOS)
            self.create_subscription(
                VehicleStateArray, topics.VEHICLE_STATES, self._on_states, qos.STATES_QOS, raw=True
            )
            self.create_subscription(IntersectionMap, topics.MAP, self._on_map, qos.MAP_QOS)
            if c.planner_driven:
                # raw: each host decodes only its own vehicles' trajectories (dsip_ros.wire)
                self.create_subscription(Plan, topics.PLAN, self._on_plan, qos.PLAN_READER_QOS, raw=True)
            # vehicle nodes: no ~/get_type_description service (2 DDS endpoints per node otherwise)
            self._no_type_service = Parameter("start_type_description_service", Parameter.Type.BOOL, False)
            self._steady = Clock(clock_type=ClockType.STEADY_TIME)
            if c.planner_driven and c.sync == "lockstep":   # only planning steps ever wait
                self.create_timer(0.02, self._check_pending, clock=self._steady)

        # --- inputs -------------------------------------------------------------------------
        def _on_map(self, msg) -> None:
            try:
                self._bounds = Bounds(msg.min_x_m, msg.min_y_m, msg.max_x_m, msg.max_y_m)
            except ValueError as exc:
                self.get_logger().error(f"map {msg.network_id!r} rejected: {exc}")
            area = [(p.x, p.y) for p in msg.conflict_area.points]
            try:
                self._junction = JunctionArea(area) if area else None
            except ValueError as exc:
                self.get_logger().error(f"junction of map {msg.network_id!r} unusable: {exc}")

        def _on_plan(self, data: bytes) -> None:
            try:
                _, step = plan_header_from_cdr(data)
            except ValueError as exc:
                self.stats.bad_messages += 1
                self.get_logger().warning(f"unreadable plan: {exc}")
                return
            if self._link is None:
                self._receive_plan(data, step)
                return
            self._link.offer(data, now_s=self._now_s or 0.0, key=step)
            self._deliver_due()
            if self._pending is not None and self._pending.step == step and step not in self._plans:
                # lockstep: this step's plan reached the faulty link, which lost or holds it: the
                # vehicles go on with what they have, as they would on a real clock
                pending, self._pending = self._pending, None
                self._answer(pending)

        def _deliver_due(self) -> None:
            if self._link is None:
                return
            for data in self._link.due(self._now_s or 0.0):
                self._receive_plan(data, plan_header_from_cdr(data)[1])
            self.stats.link = self._link.counts()

        def _receive_plan(self, data: bytes, step: int) -> None:
            """A plan as it comes off the link: verified (when signing is on), then kept for its step."""
            if self._verifier is not None:
                t0 = time.perf_counter()
                reason = self._verifier.check(data, self._now_s)
                self.stats.verify_s += time.perf_counter() - t0
                if reason is not None:
                    self.stats.plan_rejections[reason] += 1
                    self.get_logger().warning(f"plan of step {step} rejected: {reason}",
                                              throttle_duration_sec=2.0)
                    return
                self.stats.plans_verified += 1
            self.stats.plans_received += 1
            self._plans[step] = data
            if self.config.sync == "realtime":
                self._apply_plans(up_to_step=None, target_time_s=(self._now_s or 0.0) + self._step_length_s)
            elif self._pending is not None and step == self._pending.step:
                pending, self._pending = self._pending, None
                self._answer(pending)

        def _owns(self, vid: str) -> bool:
            owned = self._owner_cache.get(vid)
            if owned is None:
                owned = host_for_vehicle(vid, self.config.num_hosts) == self.config.host_index
                self._owner_cache[vid] = owned
            return owned

        def _on_states(self, data: bytes) -> None:
            try:
                header, all_headings = wire.decode_state_headings(data)
            except wire.WireError as exc:
                self.stats.bad_messages += 1
                self.get_logger().warning(f"unreadable states message: {exc}")
                return
            step = header.step
            self._now_s = header.time_s
            self._step_length_s = header.step_length_s
            self._deliver_due()
            headings = {vid: h for vid, h in all_headings if self._owns(vid)}
            self._sync_vehicles(headings)
            if self._pending is not None:
                # the bridge moved on without us (its timeout): that step is lost
                self.stats.steps_skipped += 1
                self._pending = None
            pending = _Pending(step, header.time_s, header.step_length_s, headings, time.monotonic())
            if (self.config.sync == "lockstep" and needs_plan(step, self.config.planner_driven)
                    and step not in self._plans):
                self._pending = pending
                return
            self._answer(pending)

        def _check_pending(self) -> None:
            p = self._pending
            if p is not None and time.monotonic() - p.since_wall_s > self.config.plan_wait_s:
                self.stats.plan_waits_timed_out += 1
                self.get_logger().warning(
                    f"no plan for step {p.step} within {self.config.plan_wait_s} s: answering with the "
                    "latest trajectories"
                )
                self._pending = None
                self._answer(p)

        # --- vehicles -----------------------------------------------------------------------
        def _sync_vehicles(self, headings: dict[str, float]) -> None:
            for vid in [v for v in self._executors if v not in headings]:
                self._executors.pop(vid)
                node = self._nodes.pop(vid, None)
                if node is not None:
                    t0 = time.perf_counter()
                    node.destroy_node()
                    self.stats.node_destroy_s += time.perf_counter() - t0
                    self.stats.nodes_destroyed += 1
                self._owner_cache.pop(vid, None)
            for vid in headings:
                if vid not in self._executors:
                    self._executors[vid] = VehicleExecutor(vid)
                    if self.config.vehicle_nodes:
                        self._create_vehicle_node(vid)
            self.stats.max_active = max(self.stats.max_active, len(self._executors))

        def _create_vehicle_node(self, vid: str) -> None:
            t0 = time.perf_counter()
            try:
                node = Node(
                    vehicle_node_name(vid), context=self.context, use_global_arguments=False,
                    enable_rosout=False, start_parameter_services=False,
                    parameter_overrides=[self._no_type_service],
                )
            except Exception as exc:  # a bad name or a failing rcl call must not stop the host
                self.get_logger().error(f"could not create the node of vehicle {vid!r}: {exc}")
                return
            node.declare_parameter("vehicle_id", vid)
            node.declare_parameter("host_index", self.config.host_index)
            self._nodes[vid] = node
            self.stats.node_create_s += time.perf_counter() - t0
            self.stats.nodes_created += 1

        def _apply_plans(self, up_to_step: int | None, target_time_s: float) -> None:
            """Take on the plans received up to ``up_to_step`` (all: None) for the command that
            targets ``target_time_s``; a late plan that would make a vehicle jump is refused."""
            for step in sorted(self._plans):
                if up_to_step is not None and step > up_to_step:
                    break
                data = self._plans.pop(step)
                try:
                    plan = wire.decode_plan(data, self._executors)
                except wire.WireError as exc:
                    self.stats.bad_messages += 1
                    self.get_logger().warning(f"unreadable plan of step {step}: {exc}")
                    continue
                refusal = late_switch_refusal(self._executors, plan.trajectories, plan.start_time_s,
                                              target_time_s, self._step_length_s, self._switch)
                if refusal is not None:
                    self.stats.late_plans_refused += 1
                    self.get_logger().warning(
                        f"plan of step {step} refused: it starts at {plan.start_time_s:.2f} s, taken on at "
                        f"{target_time_s:.2f} s it would make a vehicle jump ({refusal})",
                        throttle_duration_sec=2.0)
                    continue
                if plan.plan_id:            # plan 0: no plan this period (the planner had none)
                    self._newest_plan_s = max(self._newest_plan_s or plan.time_s, plan.time_s)
                for traj in plan.trajectories:
                    self._executors[traj.vehicle_id].offer(traj)
                for vid, why in plan.rejected:
                    self.stats.trajectories_rejected += 1
                    self.get_logger().warning(f"trajectory of {vid!r} rejected: {why}")
                planned = {traj.vehicle_id for traj in plan.trajectories}
                for vid, executor in self._executors.items():
                    if vid not in planned and executor.withdraw(plan.plan_id, plan.start_time_s):
                        self.stats.trajectories_withdrawn += 1

        # --- output -------------------------------------------------------------------------
        def _answer(self, p: _Pending) -> None:
            c = self.config
            cmd_step = p.step + 1   # commands are stamped with the step they are executed in
            me = host_id(c.host_index)
            if not c.planner_driven:
                # every vehicle is SUMO's: MODE_SUMO bytes without building a command object each
                # (the same bytes as fallback_command(...) per vehicle through encode_commands)
                ids = list(p.headings)
                self.stats.fallbacks[REASON_CONTROLLER] += len(ids)
                self._pub.publish(wire.encode_sumo_commands(cmd_step, me, p.time_s, ids, REASON_CONTROLLER))
                self._count_answer(p, len(ids))
                return
            target_time_s = p.time_s + p.step_length_s
            self._apply_plans(up_to_step=p.step, target_time_s=target_time_s)
            late = sum(ex.late_switches for ex in self._executors.values())
            if self._degraded(target_time_s):
                self.stats.degraded_steps += 1
                cmds = degraded_commands(self._executors, p.headings, cmd_step, p.time_s, p.step_length_s,
                                         self._bounds, self._junction, self._degradation, self._manoeuvre)
            else:
                self._manoeuvre.reset()
                cmds = [self._executors[vid].command(cmd_step, target_time_s, self._bounds, heading)
                        for vid, heading in p.headings.items() if vid in self._executors]
            self.stats.late_switches += sum(ex.late_switches for ex in self._executors.values()) - late
            for cmd in cmds:
                if cmd.mode == MODE_SUMO:
                    self.stats.fallbacks[reason_key(cmd.reason)] += 1
                else:
                    self.stats.trajectory_commands += 1
                    if cmd.reason:
                        self.stats.note_degraded(cmd.vehicle_id, cmd.reason)
            self._pub.publish(wire.encode_commands(cmd_step, me, p.time_s, cmds))
            self._count_answer(p, len(cmds))

        def _degraded(self, target_time_s: float) -> bool:
            """No fresh verified plan: the newest one is older than ``fresh_plan_s`` (a host that
            never had one is not degraded: its vehicles have nothing to follow and are SUMO's)."""
            newest = self._newest_plan_s
            return newest is not None and target_time_s - newest > self._degradation.fresh_plan_s

        def _count_answer(self, p: _Pending, n_commands: int) -> None:
            self.stats.steps_answered += 1
            self.stats.commands += n_commands
            self._last_step = p.step

        def vehicle_node_count(self) -> int:
            return len(self._nodes)

        def flush(self, timeout_s: float = 2.0) -> None:
            """Wait until every reliable reader acknowledged the commands sent (best effort)."""
            from rclpy.duration import Duration

            try:
                self._pub.wait_for_all_acked(Duration(seconds=timeout_s))
            except Exception as exc:  # the context may already be shut down
                self.get_logger().debug(f"could not wait for acknowledgements: {exc}")

        def close(self) -> None:
            for node in self._nodes.values():
                node.destroy_node()
            self._nodes.clear()
            self._executors.clear()

    cfg = config_overrides or HostConfig()
    return _Host(cfg)


def _config_from_argv(argv: list[str]) -> tuple[HostConfig, str]:
    """``--host-index i --num-hosts n`` (and the other fields) from the command line, before --ros-args."""
    import argparse

    p = argparse.ArgumentParser(prog="dsip-executor-host")
    p.add_argument("--host-index", type=int, default=0)
    p.add_argument("--num-hosts", type=int, default=1)
    p.add_argument("--controller", default="fixed-time")
    p.add_argument("--sync", default="lockstep")
    p.add_argument("--no-vehicle-nodes", action="store_true")
    p.add_argument("--plan-wait-s", type=float, default=HostConfig.plan_wait_s)
    p.add_argument("--stats-file", default="")
    p.add_argument("--verify-key", default="", metavar="FILE",
                   help="the planner's public key (plan_verify_key.pem, `dsip keys`): plans are verified")
    p.add_argument("--allow-unsigned", action="store_true",
                   help="execute plans without verifying them (no key; tests and benchmarks only)")
    p.add_argument("--max-plan-age-s", type=float, default=HostConfig.max_plan_age_s)
    p.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="a link fault on this host's plan subscription (dsip_ros.faults)")
    p.add_argument("--command-subscribers", type=int, default=HostConfig.command_subscribers,
                   help="readers of the commands topic to match before answering (bridge [+ recorder])")
    ns, _ = p.parse_known_args(argv)
    cfg = HostConfig(host_index=ns.host_index, num_hosts=ns.num_hosts, controller=ns.controller,
                     sync=ns.sync, vehicle_nodes=not ns.no_vehicle_nodes, plan_wait_s=ns.plan_wait_s,
                     command_subscribers=ns.command_subscribers, verify_key_file=ns.verify_key,
                     allow_unsigned=ns.allow_unsigned, max_plan_age_s=ns.max_plan_age_s,
                     faults=tuple(ns.fault))
    for spec in cfg.faults:
        parse_fault(spec)          # a bad SPEC stops the host before it starts (FaultSpecError)
    return cfg, ns.stats_file


def _wait_for_command_readers(node, wanted: int, timeout_s: float = 30.0) -> None:
    """Wait until the commands publisher has matched ``wanted`` readers (or the timeout passes).

    Matching happens in DDS's own threads; the node is NOT spun meanwhile, so no step is answered
    (and no command published) before every reader can receive it. The first states message waits
    in the subscription's queue, and the lockstep bridge waits for the answer.
    """
    deadline = time.monotonic() + timeout_s
    while node._pub.get_subscription_count() < wanted and time.monotonic() < deadline:
        time.sleep(0.02)
    have = node._pub.get_subscription_count()
    if have < wanted:
        node.get_logger().warning(
            f"only {have} of {wanted} readers of the commands topic matched within {timeout_s:.0f} s; "
            "going on (commands sent before a reader matches are lost to it)"
        )


def main(args: list[str] | None = None) -> None:
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    argv = sys.argv[1:] if args is None else list(args)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[:argv.index("--ros-args")] if "--ros-args" in argv else argv
    try:
        cfg, stats_file = _config_from_argv(own)
    except ValueError as exc:
        print(f"dsip-executor-host: {exc}", file=sys.stderr)
        raise SystemExit(2) from exc
    rclpy.init(args=["dsip-executor-host", *ros_args])
    node = None
    try:
        try:
            node = build_host_node(cfg)
        except ValueError as exc:       # a key file that cannot be used (signing.KeyFileError)
            print(f"dsip-executor-host: {exc}", file=sys.stderr)
            raise SystemExit(2) from exc
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        _wait_for_command_readers(node, cfg.command_subscribers)
        print(f"HOST READY {host_id(cfg.host_index)}", flush=True)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            stats = node.stats.to_json_dict()
            print("HOST STATS " + json.dumps(stats), flush=True)
            if stats_file:
                with open(stats_file, "w") as fh:
                    json.dump(stats, fh, indent=2)
            node.flush()
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
