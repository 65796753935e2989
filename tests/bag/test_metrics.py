"""Metrics recomputed from a bag equal the collector fed live with the same snapshots."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from rclpy.serialization import serialize_message

from dsip_ros import topics
from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.metrics import MetricsUnavailableError, metrics_from_bag, transitions
from dsip_ros.bag.writer import BagWriter
from dsip_ros.conversions import map_to_msg, snapshot_to_msg
from dsip_ros.types import IntersectionMap, LaneShape, StateSnapshot, VehicleState

metrics = pytest.importorskip("sim_bridge.metrics")

LANE = LaneShape("in_0", "in", 0, 3.2, 5.0, ((0.0, 0.0), (100.0, 0.0)))
IMAP = IntersectionMap("test", (LANE,), (("in", ("in_0",)),), (-10.0, -10.0, 110.0, 10.0))


def _vehicle(vid: str, x: float, speed: float) -> VehicleState:
    return VehicleState(id=vid, x_m=x, y_m=0.0 if vid != "c" else 40.0, heading_rad=0.0, speed_mps=speed,
                        accel_mps2=0.0, lane_id="in_0", route_edges=("in",))


def _snapshots() -> list[StateSnapshot]:
    snaps = []
    for step in range(60):
        vehicles = [_vehicle("a", 2.0 * step * 0.1, 2.0)]
        if step >= 10:
            vehicles.append(_vehicle("b", 1.0 * (step - 10) * 0.1, 1.0))
        if step < 30:
            vehicles.append(_vehicle("c", 50 + 4.0 * step * 0.1, 4.0))   # arrives after step 29
        snaps.append(StateSnapshot(step=step, time_s=0.1 * (step + 1), step_length_s=0.1,
                                   vehicles=tuple(vehicles)))
    return snaps


def _bag(path: Path, snaps: list[StateSnapshot]) -> None:
    custom = {"controller": "fixed-time", "layout": "4", "density": "MedD", "seed": "9", "duration_s": "6"}
    with BagWriter(path, custom_data=custom) as w:
        w.add_topic(TopicInfo(topics.MAP, "dsip_msgs/msg/IntersectionMap"))
        w.add_topic(TopicInfo(topics.VEHICLE_STATES, "dsip_msgs/msg/VehicleStateArray"))
        w.write(topics.MAP, serialize_message(map_to_msg(IMAP)), 1)
        for s in snaps:
            w.write(topics.VEHICLE_STATES, serialize_message(snapshot_to_msg(s)), 2 + s.step)


def test_bag_metrics_equal_live_metrics(tmp_path: Path) -> None:
    snaps = _snapshots()
    _bag(tmp_path / "run", snaps)
    from_bag = metrics_from_bag(tmp_path / "run")
    live = metrics.MetricsCollector(
        metrics.RunMetadata("fixed-time", 4, "MedD", 9, 6.0), speed_limit_mps=13.89, step_length_s=0.1,
        lane_speed_limits_mps={"in_0": 5.0},
    )
    for snap, departed, arrived in transitions(snaps):
        live.update(snap, departed, arrived, 0)
    expected = live.result().to_json_dict()
    assert from_bag.pop("snapshots_in_bag") == 60 and from_bag.pop("source") == "bag"
    for key, value in expected.items():
        got = from_bag[key]
        assert got == value or (isinstance(value, float) and math.isnan(value) and math.isnan(got)), key
    assert from_bag["vehicles_departed"] == 3 and from_bag["vehicles_arrived"] == 1
    # the map's 5 m/s lane limit was used: "b" at 1 m/s loses 0.8 s per simulated second
    assert from_bag["mean_time_loss_s"] > 0 and from_bag["controller"] == "fixed-time"


def test_transitions_from_id_sets() -> None:
    snaps = _snapshots()
    steps = {s.step: (d, a) for s, d, a in transitions(snaps)}
    assert steps[0] == (("a", "c"), ())
    assert steps[10] == (("b",), ())
    assert steps[30] == ((), ("c",))


def test_bag_without_states(tmp_path: Path) -> None:
    with BagWriter(tmp_path / "empty") as w:
        w.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
    with pytest.raises(MetricsUnavailableError, match="has no /dsip/vehicle_states"):
        metrics_from_bag(tmp_path / "empty")


def test_run_metadata_reads_the_demand_and_takes_table_one_for_an_older_bag() -> None:
    from dsip_ros.bag.metrics import run_metadata

    meta = run_metadata({"density": "LowD", "demand_scale": "0.5", "demand_reading": "lanes-per-movement"},
                        10.0)
    assert (meta.density, meta.demand_scale, meta.demand_reading) == ("LowD", 0.5, "lanes-per-movement")
    older = run_metadata({"density": "LowD"}, 10.0)
    assert (older.demand_scale, older.demand_reading) == (1.0, "lanes-per-direction")
