"""Shared by the live-view tests: a small scene (the crossing map of the planner tests), a bag of
it, and the protobuf decoding of what the Foxglove server sends."""

from __future__ import annotations

import base64
from pathlib import Path

import numpy as np

from dsip_ros import topics, wire
from dsip_ros import types as t
from tests.planner_node.planner_doubles import crossing_map, south, west

STEP_S = 0.1
PLAN_EVERY = 4


def snapshot(step: int) -> t.StateSnapshot:
    """Step ``step``: w1 drives west -> east at 10 m/s, s1 stands on the southern approach."""
    time_s = step * STEP_S
    return t.StateSnapshot(step=step, time_s=time_s, step_length_s=STEP_S,
                           vehicles=(west("w1", -60.0 + 10.0 * time_s), south("s1", -30.0, speed=0.0)))


def plan(step: int, plan_id: int) -> t.Plan:
    """w1 on a 64-point diffusion trajectory, s1 on a fallback (stand still)."""
    time_s = step * STEP_S
    x0 = -60.0 + 10.0 * time_s
    w1 = t.Trajectory("w1", plan_id, time_s, STEP_S,
                      np.c_[x0 + np.arange(64) * 1.0, np.full(64, -1.6)], valid_until_s=time_s + 6.3,
                      source=t.SOURCE_DIFFUSION)
    s1 = t.Trajectory("s1", plan_id, time_s, STEP_S, np.tile([1.6, -30.0], (64, 1)),
                      valid_until_s=time_s + 6.3, source=t.SOURCE_FALLBACK)
    return t.Plan(plan_id=plan_id, step=step, time_s=time_s, trajectories=(w1, s1))


def write_scene_bag(path: Path, steps: int = 30, *, with_map: bool = True, with_states: bool = True,
                    with_plans: bool = True) -> Path:
    """A rosbag2 bag of ``steps`` steps of the crossing scene, log times = simulation time."""
    from dsip_msgs.msg import PlannerStatus
    from rclpy.serialization import serialize_message

    from dsip_ros.bag.metadata import TopicInfo
    from dsip_ros.bag.qos_yaml import QosData
    from dsip_ros.bag.writer import BagWriter
    from dsip_ros.conversions import map_to_msg, time_to_msg

    with BagWriter(path, custom_data={"scenario": "crossing"}) as writer:
        if with_map:
            writer.add_topic(TopicInfo(topics.MAP, "dsip_msgs/msg/IntersectionMap",
                                       (QosData(depth=1, durability="transient_local"),)))
            writer.write(topics.MAP, serialize_message(map_to_msg(crossing_map())), 0)
        if with_states:
            writer.add_topic(TopicInfo(topics.VEHICLE_STATES, "dsip_msgs/msg/VehicleStateArray",
                                       (QosData(),)))
        if with_plans:
            writer.add_topic(TopicInfo(topics.PLAN, "dsip_msgs/msg/Plan", (QosData(depth=2),)))
            writer.add_topic(TopicInfo(topics.PLANNER_STATUS, "dsip_msgs/msg/PlannerStatus", (QosData(),)))
        for step in range(1, steps + 1):
            log_ns = round(step * STEP_S * 1e9)
            if with_states:
                writer.write(topics.VEHICLE_STATES, wire.encode_states(snapshot(step)), log_ns)
            if with_plans and step % PLAN_EVERY == 0:
                writer.write(topics.PLAN, wire.encode_plan(plan(step, step // PLAN_EVERY)), log_ns + 1000)
                status = PlannerStatus(plan_id=step // PLAN_EVERY, step=step, query_latency_ms=12.5,
                                       vehicles_active=2, vehicles_planned=2, fallbacks=1,
                                       fallbacks_total=step // PLAN_EVERY)
                status.header.stamp = time_to_msg(step * STEP_S)
                writer.write(topics.PLANNER_STATUS, serialize_message(status), log_ns + 2000)
    return path


def message_class(channel):
    """The protobuf class of an advertised channel (its schema is a base64 FileDescriptorSet)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    files = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel.schema))
    pool = descriptor_pool.DescriptorPool()
    for proto in files.file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel.schema_name))


def decode(client, topic: str):
    """The newest message the client got on ``topic``, decoded."""
    data = client.last(topic)
    assert data is not None, f"nothing received on {topic}: {client.received.counts}"
    return message_class(client.topics()[topic]).FromString(data)


__all__ = ["crossing_map", "decode", "message_class", "plan", "snapshot", "write_scene_bag"]
