"""A run's metrics recomputed from a bag's vehicle states alone (helper A's MetricsCollector).

Each recorded ``VehicleStateArray`` becomes a ``StateSnapshot`` (``conversions.snapshot_from_msg``);
departures and arrivals are what a bag can show: ids that appear in, and vanish from, consecutive
snapshots. Vehicles still waiting to enter are not in the states, so ``pending`` is 0.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from dsip_ros import topics
from dsip_ros.bag.errors import BagFormatError
from dsip_ros.bag.reader import BagReader
from dsip_ros.types import StateSnapshot

DEFAULT_SPEED_LIMIT_MPS = 13.89


class MetricsUnavailableError(RuntimeError):
    """The metrics code (sim_bridge.metrics) is not installed, or the bag has no states."""


def snapshots(reader: BagReader, topic: str = topics.VEHICLE_STATES) -> Iterator[StateSnapshot]:
    from dsip_msgs.msg import VehicleStateArray
    from rclpy.serialization import deserialize_message

    from dsip_ros.conversions import snapshot_from_msg

    names = {s.topic.name for s in reader.topics}
    if topic not in names:
        raise MetricsUnavailableError(f"{reader.path} has no {topic} messages (topics: {sorted(names)})")
    for message in reader.messages([topic]):
        try:
            msg = deserialize_message(message.data, VehicleStateArray)
        except Exception as exc:  # rclpy raises plain exceptions for bad CDR
            raise BagFormatError(
                f"{reader.path}: a {topic} message is not a VehicleStateArray: {exc}"
            ) from exc
        yield snapshot_from_msg(msg)


def transitions(
    stream: Iterable[StateSnapshot],
) -> Iterator[tuple[StateSnapshot, tuple[str, ...], tuple[str, ...]]]:
    """(snapshot, departed ids, arrived ids) from consecutive snapshots' id sets."""
    previous: set[str] = set()
    for snap in stream:
        current = {v.id for v in snap.vehicles}
        departed = tuple(sorted(current - previous))
        arrived = tuple(sorted(previous - current))
        previous = current
        yield snap, departed, arrived


def metrics_from_bag(path: str | Path, speed_limit_mps: float | None = None) -> dict[str, Any]:
    try:
        from sim_bridge import metrics as sim_metrics
    except ImportError as exc:
        raise MetricsUnavailableError(
            f"recomputing metrics needs sim_bridge.metrics (MetricsCollector), which is not installed: {exc}"
        ) from exc
    with BagReader(path) as reader:
        custom = reader.metadata.custom
        limit = speed_limit_mps or float(custom.get("speed_limit_mps", DEFAULT_SPEED_LIMIT_MPS))
        collector = None
        count = 0
        for snap, departed, arrived in transitions(snapshots(reader)):
            if collector is None:
                collector = sim_metrics.MetricsCollector(
                    custom, speed_limit_mps=limit, step_length_s=snap.step_length_s,
                )
            collector.update(snap, departed, arrived, 0)
            count += 1
        if collector is None:
            raise MetricsUnavailableError(f"{path} holds no vehicle states to compute metrics from")
        result = collector.result().to_json_dict()
    result["snapshots_in_bag"] = count
    return result
