"""offered_qos_profiles: rosbag2 v9 YAML round trip, adaptation rules, rclpy conversion."""

from __future__ import annotations

import pytest
import yaml

from dsip_ros.bag import qos_yaml
from dsip_ros.bag.qos_yaml import INFINITE_NS, QosData


def test_round_trip_and_infinite_durations() -> None:
    profiles = [QosData(depth=3, durability="transient_local", deadline_ns=400_000_000),
                QosData(history="keep_all", reliability="best_effort")]
    text = qos_yaml.dump(profiles)
    items = yaml.safe_load(text)
    assert items[0]["deadline"] == {"sec": 0, "nsec": 400_000_000}
    assert items[1]["lifespan"] == {"sec": 9223372036, "nsec": 854775807}
    assert items[0]["durability"] == "transient_local" and items[1]["history"] == "keep_all"
    assert qos_yaml.load(text) == profiles
    assert qos_yaml.load("") == []


def test_old_enum_form_is_read() -> None:
    [p] = qos_yaml.from_dicts([{"history": 1, "depth": 5, "reliability": 2, "durability": 1,
                                "deadline": {"sec": 1, "nsec": 0}, "liveliness": 1}])
    assert (p.history, p.reliability, p.durability, p.deadline_ns) == ("keep_last", "best_effort",
                                                                       "transient_local", 10**9)


def test_adapted_is_compatible_with_every_offer() -> None:
    latched = QosData(durability="transient_local")
    assert qos_yaml.adapted([latched, latched], 7) == QosData(depth=7, durability="transient_local")
    mixed = qos_yaml.adapted([latched, QosData(reliability="best_effort")], 7)
    assert (mixed.reliability, mixed.durability) == ("best_effort", "volatile")
    assert qos_yaml.adapted([], 1).reliability == "best_effort"
    with pytest.raises(ValueError):
        qos_yaml.adapted([latched], 0)


def test_bad_values_are_rejected() -> None:
    with pytest.raises(ValueError, match="history"):
        QosData(history="forever")
    with pytest.raises(ValueError, match="sec and nsec"):
        qos_yaml.from_dicts([{"deadline": 5}])
    with pytest.raises(ValueError, match="YAML"):
        qos_yaml.load("- [unclosed")


def test_rclpy_conversion_round_trip() -> None:
    from rclpy.qos import DurabilityPolicy, QoSProfile

    from dsip_ros.qos import PLAN_QOS

    data = qos_yaml.from_rclpy(PLAN_QOS)
    assert data.depth == 1 and data.deadline_ns == PLAN_QOS.deadline.nanoseconds
    assert data.durability == "transient_local"
    back = qos_yaml.to_rclpy(data)
    assert back.deadline.nanoseconds == PLAN_QOS.deadline.nanoseconds
    assert back.reliability == PLAN_QOS.reliability and back.depth == 1
    assert back.durability == DurabilityPolicy.TRANSIENT_LOCAL
    latched = qos_yaml.to_rclpy(QosData(durability="transient_local", history="unknown", depth=0))
    assert isinstance(latched, QoSProfile) and latched.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert latched.depth == 1
    assert qos_yaml.from_rclpy(QoSProfile(depth=1)).deadline_ns in (0, INFINITE_NS)
