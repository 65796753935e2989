"""``dsip-recorder``: record every topic of the domain (raw CDR) into a rosbag2 MCAP bag.

Thin node: polls the graph for topics (also ones that appear later), subscribes raw with a QoS
adapted to the publishers' offers (reliable / transient-local only if every publisher offers it),
and hands bytes to ``BagWriter``. log_time = receive time (the ROS clock with --use-sim-time),
publish_time = the sender's source timestamp. SIGINT/SIGTERM finish the bag; the open chunk is
flushed every ``--flush-interval`` seconds so that a SIGKILL loses at most that much.
Prints ``RECORDER READY`` once up and ``RECORDER DONE messages=N topics=K`` after finishing.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from dsip_ros.bag import qos_yaml
from dsip_ros.bag.errors import BagError
from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.writer import BagWriter, WriterConfig

HIDDEN_PREFIX = "/_"
DRAIN_QUIET_S = 0.3
DRAIN_MAX_S = 10.0
DRAIN_BATCH = 64
RETIRE_S = 2.0        # a replaced volatile subscription is kept this long next to its transient-local one


@dataclass(frozen=True)
class RecorderConfig:
    output: Path
    topics: tuple[str, ...] = ()            # empty: every topic
    exclude: tuple[str, ...] = ()
    max_bag_size_bytes: int = 0
    max_bag_duration_s: float = 0.0
    custom: tuple[tuple[str, str], ...] = ()
    use_sim_time: bool = False
    discovery_period_s: float = 0.1
    flush_interval_s: float = 1.0
    subscription_depth: int = 1000
    include_hidden: bool = False

    def __post_init__(self) -> None:
        for name in (*self.topics, *self.exclude):
            if not name.startswith("/"):
                raise ValueError(f"topic names must be absolute (start with /), got {name!r}")
        if self.discovery_period_s <= 0 or self.flush_interval_s <= 0:
            raise ValueError("discovery period and flush interval must be > 0 s")
        if self.subscription_depth < 1:
            raise ValueError(f"subscription depth must be >= 1, got {self.subscription_depth}")
        WriterConfig(max_bag_size_bytes=self.max_bag_size_bytes, max_bag_duration_s=self.max_bag_duration_s)

    def wants(self, topic: str) -> bool:
        if topic in self.exclude:
            return False
        if self.topics:
            return topic in self.topics
        return self.include_hidden or HIDDEN_PREFIX not in topic


def parse_custom(items: list[str]) -> tuple[tuple[str, str], ...]:
    pairs = []
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(f"custom data must be KEY=VALUE, got {item!r}")
        pairs.append((key, value))
    return tuple(pairs)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dsip-recorder",
                                description="record ROS 2 traffic to a rosbag2 MCAP bag")
    p.add_argument("--output", "-o", required=True, type=Path,
                   help="bag directory to create (never overwritten)")
    p.add_argument("--topics", nargs="*", default=[], metavar="TOPIC",
                   help="record only these (default: all)")
    p.add_argument("--exclude", nargs="*", default=[], metavar="TOPIC", help="do not record these")
    p.add_argument("--max-bag-size", type=int, default=0, metavar="BYTES", help="split files at this size")
    p.add_argument("--max-bag-duration", type=float, default=0.0, metavar="S", help="split files after S s")
    p.add_argument("--custom", nargs="*", default=[], metavar="KEY=VALUE", help="custom data for metadata")
    p.add_argument("--use-sim-time", action="store_true", help="log time from /clock")
    p.add_argument("--flush-interval", type=float, default=1.0, metavar="S",
                   help="finish the open chunk every S s (bounds what a SIGKILL loses)")
    p.add_argument("--include-hidden", action="store_true", help="also record hidden topics (/_...)")
    return p


def config_from_args(args: argparse.Namespace) -> RecorderConfig:
    return RecorderConfig(
        output=args.output, topics=tuple(args.topics), exclude=tuple(args.exclude),
        max_bag_size_bytes=args.max_bag_size, max_bag_duration_s=args.max_bag_duration,
        custom=parse_custom(args.custom), use_sim_time=args.use_sim_time,
        flush_interval_s=args.flush_interval, include_hidden=args.include_hidden,
    )


def message_class(type_name: str) -> type:
    """'pkg/msg/Type' -> generated class (ImportError/AttributeError if not installed)."""
    pkg, namespace, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{namespace}"), name)


def make_recorder_node(config: RecorderConfig, writer: BagWriter):
    """Build the recorder node (rclpy must be initialised)."""
    from rclpy.clock import Clock, ClockType
    from rclpy.event_handler import SubscriptionEventCallbacks
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    class Recorder(Node):
        def __init__(self) -> None:
            super().__init__(
                "dsip_recorder",
                parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, config.use_sim_time)],
            )
            self.received: Counter[str] = Counter()
            self.last_message_s = time.monotonic()
            self.discovery_cpu_s = 0.0    # CPU seconds spent polling the graph (reported at the end)
            self.write_cpu_s = 0.0        # CPU seconds spent in the write path
            self.skipped: dict[str, str] = {}
            self._raw_subs: dict[str, object] = {}
            self._types: dict[str, str] = {}
            # topics subscribed (volatile) before any publisher existed: upgraded to the publishers'
            # durability once they appear, so a latched (transient-local) map is not missed
            self._provisional: set[str] = set()
            # the volatile subscriptions replaced by transient-local ones, kept (with their deadline)
            # until the new one has delivered the publisher's history: messages in flight to the old
            # one would be lost otherwise; while both exist, messages are recorded once
            self._retiring: dict[str, tuple[object, float]] = {}
            self._seen: dict[str, set[tuple[int, int]]] = {}
            # timers on the steady clock: with use_sim_time they must run before /clock exists
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            self.create_timer(config.discovery_period_s, self.discover, clock=steady)
            self.create_timer(config.flush_interval_s, writer.flush, clock=steady)
            self.discover()

        def discover(self) -> None:
            start = time.process_time()
            try:
                self._discover()
            finally:
                self.discovery_cpu_s += time.process_time() - start

        def _upgrade_provisional(self) -> None:
            for name in list(self._provisional):
                publishers = self.get_publishers_info_by_topic(name)
                if not publishers:
                    continue
                self._provisional.discard(name)
                offers = tuple(qos_yaml.from_rclpy(p.qos_profile) for p in publishers)
                qos = qos_yaml.adapted(offers, config.subscription_depth)
                if qos.durability != "transient_local":
                    continue  # volatile is right: keep the subscription
                # messages already queued on the volatile subscription arrived too: take them before
                # deciding, or destroying it drops them (the first message of a latched topic was
                # lost now and then, when this timer ran between its delivery and its callback)
                self._take_queued(name)
                if self.received[name]:
                    continue  # the messages already arrive: keep the subscription
                # the old subscription stays until the new one has taken over: a message could be
                # in flight to it now (a latched topic lost its first messages when the publisher's
                # history was shorter than what it had already sent)
                self._retiring[name] = (self._raw_subs.pop(name), time.monotonic() + RETIRE_S)
                self._seen[name] = set()
                self._raw_subs[name] = self._subscribe(message_class(self._types[name]), name, qos)
                self.get_logger().info(f"re-subscribed {name} as transient-local (its publisher latches)")

        def retire_replaced(self, final: bool = False) -> None:
            """Destroy the replaced subscriptions whose time is up (all of them when ``final``),
            recording what is still queued on them first."""
            now = time.monotonic()
            for name, (sub, deadline) in list(self._retiring.items()):
                if not final and now < deadline:
                    continue
                self._take_queued(name, sub)
                self.destroy_subscription(sub)
                del self._retiring[name]
                self._seen.pop(name, None)

        def _discover(self) -> None:
            self.retire_replaced()
            self._upgrade_provisional()
            for name, types in self.get_topic_names_and_types():
                if name in self._raw_subs or name in self.skipped or not config.wants(name):
                    continue
                type_name = types[0]
                if len(types) > 1:
                    self.get_logger().warning(f"{name} has several types {types}; recording {type_name}")
                try:
                    cls = message_class(type_name)
                except (ImportError, AttributeError, ValueError) as exc:
                    self.skipped[name] = f"type {type_name} is not installed ({exc})"
                    self.get_logger().error(f"not recording {name}: {self.skipped[name]}")
                    continue
                publishers = self.get_publishers_info_by_topic(name)
                if publishers:
                    offers = tuple(qos_yaml.from_rclpy(p.qos_profile) for p in publishers)
                    self._add_topic(name, type_name, publishers)
                    qos = qos_yaml.adapted(offers, config.subscription_depth)
                else:
                    # only subscribers so far (e.g. the bridge's command subscription before any host
                    # publishes): subscribe now, so that no first messages are lost to discovery;
                    # reliable if every subscriber is (a reliable reader only matches reliable writers)
                    readers = tuple(qos_yaml.from_rclpy(s.qos_profile)
                                    for s in self.get_subscriptions_info_by_topic(name))
                    qos = qos_yaml.adapted(readers, config.subscription_depth)
                    qos = qos_yaml.QosData(history="keep_last", depth=qos.depth, reliability=qos.reliability,
                                           durability="volatile")
                    self._provisional.add(name)
                self._types[name] = type_name
                self._raw_subs[name] = self._subscribe(cls, name, qos)
                self.get_logger().info(f"recording {name} ({type_name})")

        def _subscribe(self, cls: type, name: str, qos: qos_yaml.QosData):
            events = SubscriptionEventCallbacks(matched=partial(self._on_matched, name))
            return self.create_subscription(cls, name, partial(self._on_message, name),
                                            qos_yaml.to_rclpy(qos), raw=True, event_callbacks=events)

        def _on_matched(self, name: str, status) -> None:
            """DDS matched (or unmatched) a publisher with our reader: only from now on can its
            messages arrive (a publisher's matched count says nothing of ours)."""
            self.get_logger().debug(f"{name}: {status.current_count} publisher(s) matched")

        def register_silent_topics(self) -> None:
            """Topics subscribed before any publisher and never written to still go into the bag."""
            for name, type_name in self._types.items():
                if not writer.has_topic(name):
                    self._add_topic(name, type_name, self.get_publishers_info_by_topic(name))

        def _add_topic(self, name: str, type_name: str, publishers) -> None:
            """Register the topic in the bag with its publishers' offered QoS."""
            offers = tuple(qos_yaml.from_rclpy(p.qos_profile) for p in publishers)
            type_hash = str(publishers[0].topic_type_hash) if publishers else ""
            writer.add_topic(TopicInfo(name=name, type=type_name, offered_qos=offers,
                                       type_hash=type_hash if type_hash.startswith("RIHS") else ""))

        def _on_message(self, topic: str, data: bytes, info: dict) -> None:
            start = time.process_time()
            self._record(topic, data, info)
            # take what else is already queued on this topic in the same wake-up: under load this
            # saves the executor a wait-set round trip per message (as rclpy's executor takes it)
            self._take_queued(topic)
            self.write_cpu_s += time.process_time() - start

        def _take_queued(self, topic: str, sub=None) -> None:
            """Record up to ``DRAIN_BATCH`` messages already queued on the topic's subscription (or
            on ``sub``, a replaced one)."""
            sub = self._raw_subs.get(topic) if sub is None else sub
            if sub is None:
                return
            with sub.handle:
                for _ in range(DRAIN_BATCH):
                    taken = sub.handle.take_message(sub.msg_type, True)
                    if taken is None:
                        break
                    self._record(topic, taken[0], taken[1])

        def _record(self, topic: str, data: bytes, info: dict) -> None:
            seen = self._seen.get(topic)
            if seen is not None:       # two subscriptions overlap: each message once
                key = (int(info.get("source_timestamp") or 0),
                       int(info.get("publication_sequence_number") or 0))
                if key[0] and key[1]:
                    if key in seen:
                        return
                    seen.add(key)
            if not writer.has_topic(topic):  # subscribed before a publisher existed: offers known now
                self._add_topic(topic, self._types[topic], self.get_publishers_info_by_topic(topic))
            if config.use_sim_time:
                log_ns = self.get_clock().now().nanoseconds
            else:
                log_ns = int(info.get("received_timestamp") or time.time_ns())
            publish_ns = int(info.get("source_timestamp") or log_ns)
            try:
                writer.write(topic, data, log_ns, publish_ns, info.get("publication_sequence_number") or 0)
            except (BagError, ValueError, OSError) as exc:
                self.get_logger().error(f"could not write a message of {topic}: {exc}")
                return
            self.received[topic] += 1
            self.last_message_s = time.monotonic()

    return Recorder()


def main(args: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if args is None else args)
    ros_args: list[str] = []
    if "--ros-args" in argv:  # ROS arguments (remapping, logging) go to rclpy, ours to argparse
        cut = argv.index("--ros-args")
        argv, ros_args = argv[:cut], argv[cut:]
    try:
        config = config_from_args(build_parser().parse_args(argv))
    except ValueError as exc:
        print(f"dsip-recorder: {exc}", file=sys.stderr)
        return 2
    writer = BagWriter(config.output, WriterConfig(max_bag_size_bytes=config.max_bag_size_bytes,
                                                   max_bag_duration_s=config.max_bag_duration_s),
                       custom_data=dict(config.custom))
    try:
        writer.open()
    except BagError as exc:
        print(f"dsip-recorder: {exc}", file=sys.stderr)
        return 2

    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    stop = threading.Event()

    def request_stop(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    rclpy.init(args=["dsip-recorder", *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    node = None
    cpu_start = time.process_time()
    try:
        node = make_recorder_node(config, writer)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        print("RECORDER READY", flush=True)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
        # take what is still queued: until nothing arrived for DRAIN_QUIET_S (at most DRAIN_MAX_S)
        drain_end = time.monotonic() + DRAIN_MAX_S
        while time.monotonic() < drain_end and time.monotonic() - node.last_message_s < DRAIN_QUIET_S:
            executor.spin_once(timeout_sec=0.02)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                node.retire_replaced(final=True)      # what is still queued on a replaced subscription
            except Exception as exc:  # never lose the bag over this
                print(f"dsip-recorder: could not drain a replaced subscription: {exc}", file=sys.stderr)
            try:
                node.register_silent_topics()
            except Exception as exc:  # never lose the bag over this
                print(f"dsip-recorder: could not register silent topics: {exc}", file=sys.stderr)
        metadata = writer.close()
        if node is not None:
            if node.skipped:
                print(f"dsip-recorder: skipped topics: {node.skipped}", file=sys.stderr)
            node.destroy_node()
        rclpy.try_shutdown()
    stats = ""
    if node is not None:
        stats = (f" cpu_s={time.process_time() - cpu_start:.2f} discovery_cpu_s={node.discovery_cpu_s:.2f}"
                 f" write_cpu_s={node.write_cpu_s:.2f}")
    print(f"RECORDER DONE messages={metadata.message_count} topics={len(metadata.topics)}{stats}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
