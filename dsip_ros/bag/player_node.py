"""Thin player node: publish a bag's recorded CDR bytes with their recorded timing and QoS.

Publishers get a QoS adapted from the recorded offers (reliable / transient-local only when every
recorded publisher offered it). Topics whose type is not installed are skipped and reported.
``/clock`` (rosgraph_msgs/Clock) is published from bag time with ``clock_hz`` > 0; the bag's own
recorded ``/clock`` is then not replayed. ``poll_key`` (e.g. the keyboard) returning " " toggles
pause. Timing: ``player.PlaybackClock``.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

from dsip_ros.bag import qos_yaml
from dsip_ros.bag.player import PlaybackClock, PlaybackConfig, select_topics, with_start_offset
from dsip_ros.bag.reader import BagReader
from dsip_ros.bag.recorder_node import message_class

CLOCK_TOPIC = "/clock"
_NS = 1_000_000_000


@dataclass
class PlaybackResult:
    published: Counter = field(default_factory=Counter)
    skipped: dict[str, str] = field(default_factory=dict)
    loops: int = 0
    unmatched: list[str] = field(default_factory=list)


def make_player_node(reader: BagReader, config: PlaybackConfig):
    """Node with one publisher per playable topic (rclpy must be initialised)."""
    from rclpy.node import Node

    from dsip_ros.qos import CLOCK_QOS

    class Player(Node):
        def __init__(self) -> None:
            super().__init__("dsip_player", start_parameter_services=False)
            self.result = PlaybackResult()
            available = [s.topic.name for s in reader.topics]
            exclude = list(config.exclude)
            if config.clock_hz > 0 and CLOCK_TOPIC in available and CLOCK_TOPIC not in exclude:
                exclude.append(CLOCK_TOPIC)
            self.topics = []
            self.publishers_by_topic = {}
            self.latched: set[str] = set()
            for name in select_topics(available, config.topics, exclude):
                stats = reader.metadata.topic(name)
                try:
                    cls = message_class(stats.topic.type)
                except (ImportError, AttributeError, ValueError) as exc:
                    self.result.skipped[name] = f"type {stats.topic.type} is not installed ({exc})"
                    continue
                offers = stats.topic.offered_qos
                depth = max([10, *(o.depth for o in offers)])
                adapted = qos_yaml.adapted(offers, depth) if offers else qos_yaml.QosData(depth=depth)
                if adapted.durability == "transient_local":
                    self.latched.add(name)
                self.publishers_by_topic[name] = self.create_publisher(cls, name, qos_yaml.to_rclpy(adapted))
                self.topics.append(name)
            self.required_subscribers: dict[str, int] = {}
            self.clock_pub = None
            if config.clock_hz > 0:
                from rosgraph_msgs.msg import Clock

                self.clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS)

        def publish_clock(self, bag_ns: int) -> None:
            from builtin_interfaces.msg import Time
            from rosgraph_msgs.msg import Clock

            if self.clock_pub is not None:
                self.clock_pub.publish(Clock(clock=Time(sec=bag_ns // _NS, nanosec=bag_ns % _NS)))

        def wait_for_acks(self, timeout_s: float) -> None:
            """Let reliable subscribers receive everything before the publishers go away."""
            from rclpy.duration import Duration

            deadline = time.monotonic() + timeout_s
            for pub in self.publishers_by_topic.values():
                left = max(deadline - time.monotonic(), 0.0)
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))

        def wait_until_recorded(self, timeout_s: float, recorder: str = "dsip_recorder") -> list[str]:
            """Wait until node ``recorder`` subscribes to every published, non-hidden topic of the
            graph (e.g. a planner's outputs); returns the topics still not recorded."""
            deadline = time.monotonic() + timeout_s
            while True:
                missing = []
                for name, _types in self.get_topic_names_and_types():
                    if "/_" in name or not self.get_publishers_info_by_topic(name):
                        continue
                    if not any(s.node_name == recorder for s in self.get_subscriptions_info_by_topic(name)):
                        missing.append(name)
                if not missing or time.monotonic() >= deadline:
                    return missing
                time.sleep(0.05)

        def wait_for_subscribers(self, timeout_s: float) -> list[str]:
            deadline = time.monotonic() + timeout_s
            pending = list(self.topics)
            while pending and time.monotonic() < deadline:
                pending = [t for t in pending if self.publishers_by_topic[t].get_subscription_count()
                           < self.required_subscribers.get(t, 1)]
                if pending:
                    time.sleep(0.02)
            return pending

    return Player()


def play(node, reader: BagReader, config: PlaybackConfig,
         poll_key: Callable[[], str | None] = lambda: None,
         should_stop: Callable[[], bool] = lambda: False,
         on_pause: Callable[[bool], None] = lambda paused: None) -> PlaybackResult:
    """Play the bag through ``node`` (from ``make_player_node``); returns what was published."""
    result = node.result
    if config.wait_for_subscribers_s > 0:
        result.unmatched = node.wait_for_subscribers(config.wait_for_subscribers_s)
    meta = reader.metadata
    start_ns = meta.starting_time_ns + round(config.start_offset_s * _NS)
    clock = PlaybackClock(config.rate)
    clock_period = 1.0 / config.clock_hz if config.clock_hz > 0 else 0.0
    paused_first = config.start_paused
    while True:
        if config.delay_s > 0:
            time.sleep(config.delay_s)
        clock.start(start_ns, paused=paused_first)
        if paused_first:
            on_pause(True)
        paused_first = False
        next_clock = time.monotonic()
        stream = with_start_offset(reader.messages(node.topics, None), start_ns, node.latched)
        for message, immediate in stream:
            while not immediate:
                if should_stop():
                    return result
                key = poll_key()
                if key == " ":
                    on_pause(clock.toggle())
                now = time.monotonic()
                if clock_period and now >= next_clock and not clock.paused:
                    node.publish_clock(clock.bag_now_ns())
                    next_clock = max(next_clock + clock_period, now)
                wait = clock.seconds_until(message.log_time_ns)
                if wait <= 0:
                    break
                step = 0.05 if clock.paused else min(wait, 0.05)
                if clock_period:
                    step = min(step, max(next_clock - now, 0.0))
                time.sleep(step)
            node.publishers_by_topic[message.topic].publish(bytes(message.data))
            result.published[message.topic] += 1
        result.loops += 1
        if not config.loop or should_stop():
            node.wait_for_acks(5.0)
            return result
