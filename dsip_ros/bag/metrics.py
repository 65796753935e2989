"""A run's metrics recomputed from a bag alone with ``sim_bridge.metrics.MetricsCollector``.

What the bag provides: every ``VehicleStateArray`` (-> ``StateSnapshot`` via
``conversions.snapshot_from_msg``), the ``IntersectionMap`` (per-lane speed limits, so time loss
uses the same v_allowed as the live run) and the run's custom data (controller, layout, density,
demand_scale, demand_reading, seed, duration_s). Departures and arrivals are the ids that appear
in / vanish from consecutive snapshots (teleports are off, so a vanished vehicle arrived).
Not in a bag: planned departure times (so ``mean_depart_delay_s``, its incl.-waiting form and
``mean_total_delay_s`` are NaN), vehicles still waiting to enter (0) and SUMO's own warning
counts (0).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any

from dsip_ros import topics
from dsip_ros.bag.errors import BagFormatError
from dsip_ros.bag.reader import BagReader
from dsip_ros.types import StateSnapshot

DEFAULT_SPEED_LIMIT_MPS = 13.89


class MetricsUnavailableError(RuntimeError):
    """The metrics code (sim_bridge.metrics) is not installed, or the bag has no states."""


def _decode(reader: BagReader, topic: str, cls: type) -> Iterator[Any]:
    from rclpy.serialization import deserialize_message

    for message in reader.messages([topic]):
        try:
            yield deserialize_message(message.data, cls)
        except Exception as exc:  # rclpy raises plain exceptions for bad CDR
            raise BagFormatError(f"{reader.path}: a {topic} message is not a {cls.__name__}: {exc}") from exc


def snapshots(reader: BagReader, topic: str = topics.VEHICLE_STATES) -> Iterator[StateSnapshot]:
    from dsip_msgs.msg import VehicleStateArray

    from dsip_ros.conversions import snapshot_from_msg

    names = {s.topic.name for s in reader.topics}
    if topic not in names:
        raise MetricsUnavailableError(f"{reader.path} has no {topic} messages (topics: {sorted(names)})")
    for msg in _decode(reader, topic, VehicleStateArray):
        yield snapshot_from_msg(msg)


def lane_speed_limits(reader: BagReader, topic: str = topics.MAP) -> dict[str, float]:
    """Per-lane speed limits from the last recorded IntersectionMap ({} if none was recorded)."""
    from dsip_msgs.msg import IntersectionMap

    from dsip_ros.conversions import map_from_msg

    if topic not in {s.topic.name for s in reader.topics}:
        return {}
    limits: dict[str, float] = {}
    for msg in _decode(reader, topic, IntersectionMap):
        limits = {lane.lane_id: lane.speed_limit_mps for lane in map_from_msg(msg).lanes}
    return limits


def transitions(
    stream: Iterable[StateSnapshot],
) -> Iterator[tuple[StateSnapshot, tuple[str, ...], tuple[str, ...]]]:
    """(snapshot, departed ids, arrived ids) from consecutive snapshots' id sets."""
    previous: set[str] = set()
    for snap in stream:
        current = {v.id for v in snap.vehicles}
        yield snap, tuple(sorted(current - previous)), tuple(sorted(previous - current))
        previous = current


def run_metadata(custom: Mapping[str, str], simulated_s: float):
    """RunMetadata from the bag's custom data (what is missing becomes 'unknown' / -1; the demand
    Table I's as it stands)."""
    from sim_bridge.metrics import RunMetadata

    def number(key: str, default: float) -> float:
        try:
            return float(custom[key])
        except (KeyError, ValueError):
            return default

    return RunMetadata(
        controller=custom.get("controller", "unknown"), layout=int(number("layout", -1)),
        density=custom.get("density", "unknown"), seed=int(number("seed", -1)),
        duration_s=number("duration_s", simulated_s),
        # a bag from before the demand scale ran Table I as it stands
        demand_scale=number("demand_scale", 1.0),
        demand_reading=custom.get("demand_reading", "lanes-per-direction"),
    )


def metrics_from_bag(path: str | Path, speed_limit_mps: float | None = None) -> dict[str, Any]:
    """The RunMetrics JSON dict of the run recorded in ``path``, plus ``snapshots_in_bag``."""
    try:
        from sim_bridge.metrics import MetricsCollector
    except ImportError as exc:
        raise MetricsUnavailableError(
            f"recomputing metrics needs sim_bridge.metrics (MetricsCollector), which is not importable: {exc}"
        ) from exc
    with BagReader(path) as reader:
        custom = reader.metadata.custom
        limit = speed_limit_mps or float(custom.get("speed_limit_mps", DEFAULT_SPEED_LIMIT_MPS))
        lanes = lane_speed_limits(reader)
        collector = None
        count = 0
        last_time_s = math.nan
        for snap, departed, arrived in transitions(snapshots(reader)):
            if collector is None:
                # duration_s from the custom data; the bag's own span is only known at the end
                collector = MetricsCollector(run_metadata(custom, math.nan), speed_limit_mps=limit,
                                             step_length_s=snap.step_length_s, lane_speed_limits_mps=lanes)
            collector.update(snap, departed, arrived, 0)
            count += 1
            last_time_s = snap.time_s
        if collector is None:
            raise MetricsUnavailableError(f"{path} holds no vehicle states to compute metrics from")
        result = collector.result().to_json_dict()
    if not math.isfinite(float(result.get("duration_s", math.nan))):
        result["duration_s"] = last_time_s
    result["snapshots_in_bag"] = count
    result["source"] = "bag"
    return result
