"""``dsip-live``: the live view as a ROS node (thin: ROS wiring around ``server.LiveView``).

Subscribes to the map (transient-local), the vehicle states, the plans and the planner status,
and serves the scene to Foxglove over its WebSocket protocol at ``--rate-hz`` frames per
wall-clock second at most. The states and plans arrive as CDR bytes and only the newest of each is
decoded, once per frame (``dsip_ros.wire``), so a deployment stepping faster than the frame rate
costs this node little more than taking the bytes. Prints ``LIVE VIEW READY ws://HOST:PORT``
once it serves. Ctrl-C or SIGTERM stops it cleanly.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import rclpy
from dsip_msgs.msg import IntersectionMap, Plan, PlannerStatus, VehicleStateArray
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from dsip_ros import conversions, qos, topics, wire
from dsip_ros import types as t
from dsip_ros.live import scene as sc
from dsip_ros.live.server import DEFAULT_PORT, DEFAULT_RATE_HZ, LiveConfig, LiveView, LiveViewError

READY_MARKER = "LIVE VIEW READY"
DEFAULT_MAP_WAIT_S = 30.0
DONE_MARKER = "LIVE VIEW DONE"


class _Everyone:
    """``wire.decode_plan``'s wanted set: every vehicle."""

    def __contains__(self, vehicle_id: object) -> bool:
        return True


def status_view_from_msg(msg: PlannerStatus) -> sc.StatusView:
    return sc.StatusView(
        plan_id=msg.plan_id, step=msg.step, time_s=conversions.time_from_msg(msg.header.stamp),
        query_latency_ms=msg.query_latency_ms, vehicles_active=msg.vehicles_active,
        vehicles_planned=msg.vehicles_planned, vehicles_excluded=msg.vehicles_excluded,
        conflicts_found=msg.conflicts_found, conflicts_resolved=msg.conflicts_resolved,
        cbs_nodes_expanded=msg.cbs_nodes_expanded, fallbacks=msg.fallbacks,
        fallbacks_total=msg.fallbacks_total, budget_exceeded=msg.budget_exceeded,
    )


class LiveViewNode(Node):
    """Subscribes to the states once the static scene is built (or ``map_wait_s`` passed without a
    map): ``dsip run``'s bridge waits for every states subscriber before its first step, so the
    conflict zones (about 2 s of CPU) are computed before the run steps, not while it does."""

    def __init__(self, view: LiveView, map_wait_s: float = DEFAULT_MAP_WAIT_S) -> None:
        super().__init__("dsip_live")
        self.view = view
        self.bad_messages = 0
        self._states: bytes | None = None
        self._plan: bytes | None = None
        self._plan_shown: bytes | None = None
        self._states_sub = None
        self.create_subscription(IntersectionMap, topics.MAP, self.on_map, qos.MAP_QOS)
        self.create_subscription(PlannerStatus, topics.PLANNER_STATUS, self.on_status, qos.LIVE_VIEW_QOS)
        self.create_subscription(Plan, topics.PLAN, self.on_plan, qos.LIVE_VIEW_QOS, raw=True)
        self._map_deadline_s = time.monotonic() + map_wait_s
        if map_wait_s <= 0:
            self._subscribe_states()
        self.create_timer(view.config.period_s, self.on_timer)

    def _subscribe_states(self) -> None:
        if self._states_sub is None:
            self._states_sub = self.create_subscription(VehicleStateArray, topics.VEHICLE_STATES,
                                                        self.on_states, qos.LIVE_VIEW_QOS, raw=True)

    def on_map(self, msg: IntersectionMap) -> None:
        try:
            self.view.set_map(conversions.map_from_msg(msg))
        except ValueError as exc:
            self.bad_messages += 1
            self.get_logger().warning(f"cannot draw the map {msg.network_id!r}: {exc}")
        self._subscribe_states()

    def on_status(self, msg: PlannerStatus) -> None:
        self.view.set_status(status_view_from_msg(msg))

    def on_plan(self, data: bytes) -> None:
        self._plan = data

    def on_states(self, data: bytes) -> None:
        self._states = data

    def on_timer(self) -> None:
        if self._states_sub is None and time.monotonic() >= self._map_deadline_s:
            self.get_logger().warning("no map arrived: showing the vehicles without lanes and zones")
            self._subscribe_states()
        if not self.view.due():
            return
        plan, states = self._plan, self._states
        self._states = None
        try:
            if plan is not None and plan is not self._plan_shown:
                self._plan_shown = plan
                got = wire.decode_plan(plan, _Everyone())
                self.view.set_plan(t.Plan(plan_id=got.plan_id, step=got.step, time_s=got.time_s,
                                          trajectories=got.trajectories))
            if states is not None:
                self.view.set_snapshot(wire.decode_states_without_routes(states))
        except wire.WireError as exc:
            self.bad_messages += 1
            self.get_logger().warning(f"skipping a malformed message: {exc}")
        self.view.tick()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dsip-live",
                                description="serve the scene of a deployment to Foxglove over WebSocket",
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--host", default="127.0.0.1", help="address the WebSocket server binds to")
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help="WebSocket port (0: any free port)")
    p.add_argument("--rate-hz", type=float, default=DEFAULT_RATE_HZ, help="frames per second at most")
    p.add_argument("--no-zones", action="store_true",
                   help="leave the conflict zones out of the static scene")
    p.add_argument("--map-wait", type=float, default=DEFAULT_MAP_WAIT_S, metavar="S",
                   help="subscribe to the states once the map is drawn, or after S s without a map "
                        "(0: at once, for a player that publishes the map only when it plays)")
    return p


def config_from_args(args: argparse.Namespace) -> LiveConfig:
    if not (args.map_wait >= 0):
        raise ValueError(f"--map-wait must be >= 0 seconds, got {args.map_wait}")
    return LiveConfig(host=args.host, port=args.port, rate_hz=args.rate_hz,
                      scene=sc.SceneSettings(zones=not args.no_zones))


def main(args: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if args is None else args)
    ros_args: list[str] = []
    if "--ros-args" in argv:    # ROS arguments go to rclpy, ours to argparse
        cut = argv.index("--ros-args")
        argv, ros_args = argv[:cut], argv[cut:]
    try:
        parsed = build_parser().parse_args(argv)
        config = config_from_args(parsed)
    except ValueError as exc:
        print(f"dsip-live: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def request_stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    try:
        view = LiveView(config)
    except LiveViewError as exc:
        print(f"dsip-live: {exc}", file=sys.stderr)
        return 2
    rclpy.init(args=["dsip-live", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        node = LiveViewNode(view, map_wait_s=parsed.map_wait)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        print(f"{READY_MARKER} {view.url}", flush=True)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            c = view.counters
            # the CPU time of this process, the Foxglove server's threads included (dsip bench live)
            print(f"{DONE_MARKER} frames={c.frames} plans={c.plans_shown} statuses={c.statuses} "
                  f"bad_messages={node.bad_messages} cpu_s={time.process_time():.2f}", flush=True)
            node.destroy_node()
        view.close()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
