"""Record every dsip_msgs type and standard ones with dsip-recorder, replay with dsip replay:
the bytes are identical at every step, across processes; rosbags and mcap_ros2 decode the bag."""

from __future__ import annotations

import signal
import sys
import time
from functools import partial
from pathlib import Path

import pytest
import rclpy
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from dsip_ros import topics
from dsip_ros.bag.reader import BagReader
from dsip_ros.qos import MAP_QOS
from tests.bag.util import DSIP, LineWaiter
from tests.helpers.messages import filled, message_class

pytestmark = pytest.mark.integration

MSG_DIR = Path(__file__).resolve().parents[2] / "msgs" / "dsip_msgs" / "msg"
TYPES = [
    *sorted(f"dsip_msgs/msg/{p.stem}" for p in MSG_DIR.glob("*.msg")),
    "std_msgs/msg/String", "std_msgs/msg/Header", "rosgraph_msgs/msg/Clock",
    "geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/Twist", "builtin_interfaces/msg/Time",
]
QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
PER_TYPE = 3


def topic_of(type_name: str) -> str:
    pkg, _, name = type_name.split("/")
    return f"/rt/{pkg}_{name}"


def _wait(cond, timeout_s: float, node: Node) -> bool:
    deadline = time.monotonic() + timeout_s
    while not cond() and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    return cond()


def test_record_and_replay_are_byte_exact(spawn, tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    rclpy.init()
    node = Node("dsip_test_bag_roundtrip")
    try:
        # a latched map published BEFORE the recorder starts must still be recorded (transient local)
        map_msg = filled(message_class("dsip_msgs/msg/IntersectionMap"))
        map_pub = node.create_publisher(message_class("dsip_msgs/msg/IntersectionMap"), topics.MAP, MAP_QOS)
        map_pub.publish(map_msg)
        recorder = spawn([sys.executable, "-m", "dsip_ros.bag.recorder_node", "--output", str(bag),
                          "--custom", "scenario=roundtrip", "seed=5"])
        rec_out = LineWaiter(recorder)
        assert rec_out.wait_for("RECORDER READY", 30), rec_out.join(1)
        pubs = {t: node.create_publisher(message_class(t), topic_of(t), QOS) for t in TYPES}
        assert _wait(lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 30, node), \
            "the recorder did not subscribe to every new topic"
        sent: dict[str, list] = {topic_of(t): [] for t in TYPES}
        for _ in range(PER_TYPE):
            for t in TYPES:
                msg = filled(message_class(t))
                pubs[t].publish(msg)
                sent[topic_of(t)].append(msg)
        sent[topics.MAP] = [map_msg]
        type_of = {topic_of(t): message_class(t) for t in TYPES}
        type_of[topics.MAP] = type(map_msg)
        _wait(lambda: False, 1.5, node)
        recorder.send_signal(signal.SIGINT)
        assert recorder.wait(timeout=30) == 0
        assert rec_out.wait_for("RECORDER DONE", 5), rec_out.join(1)

        with BagReader(bag) as reader:
            recorded: dict[str, list[bytes]] = {}
            for m in reader.messages(list(sent)):
                recorded.setdefault(m.topic, []).append(m.data)
            meta = reader.metadata
            definitions = {s.topic.type: reader.definition(s.topic.type) for s in meta.topics}
        # the recorded bytes are the CDR as DDS delivered it (alignment padding included, which
        # Fast CDR does not zero): they decode to exactly the published messages
        assert {t: len(v) for t, v in recorded.items()} == {t: len(v) for t, v in sent.items()}
        for topic, datas in recorded.items():
            assert [deserialize_message(d, type_of[topic]) for d in datas] == sent[topic], topic
        assert meta.custom == {"scenario": "roundtrip", "seed": "5"}
        assert meta.topic(topics.MAP).topic.offered_qos[0].durability == "transient_local"
        assert meta.topic(topic_of("std_msgs/msg/String")).message_count == PER_TYPE

        # rosbags, with the types registered from the bag's own ros2msg schemas
        store = get_typestore(Stores.ROS2_JAZZY)
        for type_name, (encoding, text) in definitions.items():
            assert encoding == "ros2msg", f"{type_name} has no ros2msg schema"
            store.register(get_types_from_msg(text, type_name))
        with RosbagsReader(bag) as rr:
            conns = [c for c in rr.connections if c.topic in sent]
            decoded = [store.deserialize_cdr(raw, c.msgtype) for c, _, raw in rr.messages(connections=conns)]
        assert len(decoded) == sum(len(v) for v in sent.values())
        strings = [d.data for d in decoded if hasattr(d, "data") and isinstance(d.data, str)]
        assert len(strings) == PER_TYPE
        # mcap_ros2 decodes every message from the schemas alone
        with next(bag.glob("*.mcap")).open("rb") as f:
            n = sum(1 for item in make_reader(f, decoder_factories=[DecoderFactory()])
                    .iter_decoded_messages(topics=list(sent)))
        assert n == sum(len(v) for v in sent.values())

        # replay into raw subscriptions of this process (our own latched map publisher goes first)
        node.destroy_publisher(map_pub)
        received: dict[str, list[bytes]] = {t: [] for t in sent}
        def on_raw(topic: str, data: bytes) -> None:
            received[topic].append(data)

        for t in TYPES:
            node.create_subscription(message_class(t), topic_of(t), partial(on_raw, topic_of(t)), QOS,
                                     raw=True)
        node.create_subscription(message_class("dsip_msgs/msg/IntersectionMap"), topics.MAP,
                                 lambda data: received[topics.MAP].append(data), MAP_QOS, raw=True)
        player = spawn([*DSIP, "replay", str(bag), "--rate", "5",
                        "--wait-for-subscribers", "30", "--topics", *sent])
        done = _wait(lambda: all(len(received[t]) >= len(recorded[t]) for t in sent), 60, node)
        out = LineWaiter(player)
        assert player.wait(timeout=30) == 0, out.join()
        assert done, f"replay incomplete: { {t: len(v) for t, v in received.items()} }"
        assert received == recorded, "replayed bytes differ from the recorded ones"
    finally:
        node.destroy_node()
        rclpy.shutdown()


def test_use_sim_time_logs_bag_time_from_clock(spawn, tmp_path: Path) -> None:
    from builtin_interfaces.msg import Time
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String

    from dsip_ros.qos import CLOCK_QOS

    bag = tmp_path / "simtime"
    recorder = spawn([sys.executable, "-m", "dsip_ros.bag.recorder_node", "--output", str(bag),
                      "--use-sim-time", "--topics", "/clock", "/sim_chat"])
    out = LineWaiter(recorder)
    assert out.wait_for("RECORDER READY", 30), out.join(1)
    rclpy.init()
    node = Node("dsip_test_simtime")
    try:
        clock_pub = node.create_publisher(Clock, "/clock", CLOCK_QOS)
        chat = node.create_publisher(String, "/sim_chat", QOS)
        assert _wait(lambda: clock_pub.get_subscription_count() > 1 and chat.get_subscription_count() > 0,
                     30, node), "the recorder did not subscribe (its discovery must not wait for /clock)"
        for i in range(20):
            clock_pub.publish(Clock(clock=Time(sec=500 + i // 10, nanosec=(i % 10) * 100_000_000)))
            _wait(lambda: False, 0.05, node)
        chat.publish(String(data="at sim time 501.9"))
        chat.wait_for_all_acked()
        _wait(lambda: False, 0.5, node)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30) == 0
    with BagReader(bag) as reader:
        [msg] = list(reader.messages(["/sim_chat"]))
    assert 501.8e9 <= msg.log_time_ns <= 502.0e9, msg.log_time_ns
    assert msg.publish_time_ns > 1.6e18   # the sender's wall-clock source timestamp


def test_topic_known_only_from_a_subscriber_is_recorded_from_its_first_message(spawn, tmp_path: Path) -> None:
    from std_msgs.msg import String

    bag = tmp_path / "early"
    rclpy.init()
    node = Node("dsip_test_early")
    try:
        node.create_subscription(String, "/early", lambda msg: None, QOS)
        # debug: the recorder logs when DDS matches a publisher with its reader
        recorder = spawn([sys.executable, "-m", "dsip_ros.bag.recorder_node", "--output", str(bag),
                          "--topics", "/early", "/never",
                          "--ros-args", "--log-level", "dsip_recorder:=debug"])
        out = LineWaiter(recorder)
        assert out.wait_for("RECORDER READY", 30), out.join(1)
        node.create_subscription(String, "/never", lambda msg: None, QOS)
        assert _wait(lambda: node.count_subscribers("/early") >= 2 and node.count_subscribers("/never") >= 2,
                     30, node), "the recorder did not subscribe to a topic that had no publisher yet"
        latched = QoSProfile(depth=7, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        pub = node.create_publisher(String, "/early", latched)
        assert _wait(lambda: pub.get_subscription_count() >= 2, 30, node)
        # the publisher's matched count is the writer's side only: until the recorder's reader has
        # matched the writer too, DDS drops what arrives, and the writer's 7-deep history keeps only
        # the last 7 of 10 for it (1-3 messages lost in about 1 of 10 runs on 2 busy cores); no
        # subscriber can get those, so the test publishes once the recorder's reader has matched
        assert out.wait_for("/early: 1 publisher(s) matched", 30), out.join(1)
        for i in range(10):
            pub.publish(String(data=f"early {i}"))
        pub.wait_for_all_acked()
        _wait(lambda: False, 0.3, node)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30) == 0
    with BagReader(bag) as reader:
        got = [deserialize_message(m.data, String).data for m in reader.messages(["/early"])]
        stats = reader.metadata.topic("/early")
        silent = reader.metadata.topic("/never")
    assert got == [f"early {i}" for i in range(10)], out.join(1)
    # the publisher's offer (DDS discovery does not carry the depth), learnt at the first message
    assert [q.durability for q in stats.topic.offered_qos] == ["transient_local"]
    assert silent.message_count == 0 and silent.topic.type == "std_msgs/msg/String"


def test_latched_topic_first_seen_through_a_subscriber_is_recorded_once(spawn, tmp_path: Path) -> None:
    """A transient-local topic the recorder first meets as a subscriber (e.g. a planner waiting for the
    map) is upgraded to transient-local once the publisher appears: the latched message is recorded
    even if it was published before the recorder's reader matched, and exactly once."""
    bag = tmp_path / "latched"
    map_type = message_class("dsip_msgs/msg/IntersectionMap")
    rclpy.init()
    node = Node("dsip_test_latched")
    try:
        node.create_subscription(map_type, topics.MAP, lambda _msg: None, MAP_QOS)
        recorder = spawn([sys.executable, "-m", "dsip_ros.bag.recorder_node", "--output", str(bag),
                          "--topics", topics.MAP])
        out = LineWaiter(recorder)
        assert out.wait_for("RECORDER READY", 30), out.join(1)
        assert out.wait_for(f"recording {topics.MAP}", 30), out.join(1)
        publisher_node = Node("dsip_test_latched_pub")
        map_pub = publisher_node.create_publisher(map_type, topics.MAP, MAP_QOS)
        map_msg = filled(map_type)
        map_pub.publish(map_msg)   # at once: the recorder's reader has not matched this writer yet
        _wait(lambda: False, 3.0, node)
        publisher_node.destroy_node()
    finally:
        node.destroy_node()
        rclpy.shutdown()
    recorder.send_signal(signal.SIGINT)
    assert recorder.wait(timeout=30) == 0, out.join(1)
    with BagReader(bag) as reader:
        recorded = list(reader.messages([topics.MAP]))
    assert len(recorded) == 1, out.join(1)
    assert deserialize_message(recorded[0].data, map_type) == map_msg
