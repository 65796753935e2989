"""The fast CDR codec writes rclpy's layout and reads it back.

rclpy's serializer leaves alignment padding uninitialised (arbitrary bytes), so "the same bytes"
is checked as: same length, rclpy decodes ours to the same message, we decode rclpy's to the same
values.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from dsip_ros import conversions, wire
from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, StateSnapshot, VehicleCommand, VehicleState


def snapshot(n: int, seed: int = 0) -> StateSnapshot:
    rng = np.random.default_rng(seed)
    vehicles = []
    for i in range(n):
        edges = tuple(f"e{j}_{'x' * int(rng.integers(0, 7))}" for j in range(int(rng.integers(0, 4))))
        vehicles.append(VehicleState(
            id=f"veh.{i}{'é' * (i % 3)}", x_m=float(rng.normal(0, 100)), y_m=float(rng.normal(0, 100)),
            heading_rad=float(rng.uniform(-3, 3)), speed_mps=float(rng.uniform(0, 14)),
            accel_mps2=float(rng.normal()), lane_id=":C_" + "l" * int(rng.integers(0, 5)),
            route_edges=edges, route_index=int(rng.integers(-1, 3)), length_m=5.0, width_m=1.8,
        ))
    return StateSnapshot(step=12345, time_s=1234.5, step_length_s=0.1, vehicles=tuple(vehicles))


@pytest.mark.parametrize(("n", "seed"), [(0, 0), (1, 1), (7, 2), (60, 3)])
def test_states_bytes_equal_rclpy_serializer(n: int, seed: int) -> None:
    snap = snapshot(n, seed)
    msg = conversions.snapshot_to_msg(snap)
    theirs = serialize_message(msg)
    ours = wire.encode_states(snap)
    assert len(ours) == len(theirs)
    assert deserialize_message(ours, type(msg)) == deserialize_message(theirs, type(msg))
    # float32 length/width as they arrive
    expected = conversions.snapshot_from_msg(deserialize_message(theirs, type(msg)))
    assert wire.decode_states(theirs) == expected
    assert wire.decode_states(ours) == expected
    header, headings = wire.decode_state_headings(ours)
    assert (header.step, header.time_s, header.step_length_s) == (12345, 1234.5, 0.1)
    assert wire.decode_states_header(theirs) == header
    assert headings == [(v.id, v.heading_rad) for v in snap.vehicles]


def test_commands_bytes_equal_rclpy_serializer() -> None:
    from dsip_msgs.msg import VehicleCommandArray

    cmds = [
        VehicleCommand("a", 7, MODE_TRAJECTORY, 1.5, -2.25, 0.3, 12.0, plan_id=99),
        VehicleCommand("bé.c", 7, MODE_SUMO, reason="no_trajectory"),
        VehicleCommand("nan", 8, MODE_TRAJECTORY, math.nan, math.inf, -math.inf, 0.0),
    ]
    ours = wire.encode_commands(7, "executor_host_3", 0.7, cmds)
    msg = VehicleCommandArray(step=7, host_id="executor_host_3",
                              commands=[conversions.command_to_msg(c) for c in cmds])
    msg.header.stamp = conversions.time_to_msg(0.7)
    assert len(ours) == len(serialize_message(msg))
    # repr: NaN fields compare equal
    assert repr(wire.decode_commands(serialize_message(msg)).commands) == repr(tuple(cmds))
    batch = wire.decode_commands(ours)
    assert (batch.step, batch.host_id, batch.time_s) == (7, "executor_host_3", 0.7)
    assert repr(batch.commands) == repr(tuple(cmds))
    assert math.isnan(batch.commands[2].x_m) and batch.commands[2].y_m == math.inf
    # and rclpy reads our bytes
    back = deserialize_message(ours, VehicleCommandArray)
    assert repr(back.commands) == repr(msg.commands) and back.host_id == msg.host_id and back.step == 7
    assert math.isnan(back.commands[2].x_m)


def test_a_states_header_needs_only_its_own_bytes_and_garbage_is_refused() -> None:
    data = wire.encode_states(snapshot(5))
    head = wire.decode_states_header(data[:40])      # the vehicles are cut off: the header is whole
    assert (head.step, head.time_s, head.step_length_s) == (12345, 1234.5, 0.1)
    for bad in (b"", b"\x07\x07\x00\x00 not a states message", data[:12]):
        with pytest.raises(wire.WireError):
            wire.decode_states_header(bad)
    with pytest.raises(wire.WireError):
        wire.decode_states(data[:40])


def test_malformed_bytes_raise_wire_error() -> None:
    good = wire.encode_commands(1, "h", 0.0, [VehicleCommand("a", 1, MODE_SUMO)])
    for bad in (b"", b"\x07\x07\x00\x00", good[:-3], good[:30]):
        with pytest.raises(wire.WireError):
            wire.decode_commands(bad)
    huge = bytearray(wire.encode_states(snapshot(1)))
    # encapsulation 4 + stamp 8 + "map" 8 + step 8 + step_length 8 -> the vehicle count at byte 36
    assert huge[36:40] == (1).to_bytes(4, "little")
    huge[36:40] = (10**6).to_bytes(4, "little")
    with pytest.raises(wire.WireError):
        wire.decode_states(bytes(huge))


def _plan_msg(seed: int):
    from dsip_msgs.msg import Plan, TrajectoryPoint
    from dsip_msgs.msg import Trajectory as TrajectoryMsg

    from dsip_ros import types as t

    rng = np.random.default_rng(seed)
    trajs = []
    for i in range(12):
        n = int(rng.integers(1, 40))
        kw = {}
        if i % 3 == 1:
            kw["headings_rad"] = rng.uniform(-3, 3, n)
        if i % 4 == 2:
            kw["speeds_mps"] = rng.uniform(0, 14, n)
        trajs.append(conversions.trajectory_to_msg(t.Trajectory(
            vehicle_id=f"v{i}{'#' * (i % 5)}", plan_id=40 + i, start_time_s=float(rng.uniform(0, 99)),
            time_step_s=0.1, points_xy_m=rng.normal(0, 50, (n, 2)), valid_until_s=120.5, source=i % 3, **kw,
        )))
    empty = TrajectoryMsg(vehicle_id="empty", plan_id=1)
    mixed = TrajectoryMsg(vehicle_id="mixed", plan_id=1,
                          points=[TrajectoryPoint(x_m=1.0, has_heading=True), TrajectoryPoint(x_m=2.0)])
    msg = Plan(plan_id=77, step=400, trajectories=[*trajs, empty, mixed])
    msg.header.stamp = conversions.time_to_msg(40.0)
    msg.header.frame_id = "map"
    return msg


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_plan_decoder_matches_conversions_for_the_wanted_vehicles(seed: int) -> None:
    from dsip_msgs.msg import Plan

    msg = _plan_msg(seed)
    data = serialize_message(msg)
    ids = [tr.vehicle_id for tr in msg.trajectories]
    wanted = set(ids[::2]) | {"empty", "mixed", "not_in_plan"}
    got = wire.decode_plan(data, wanted)
    assert (got.plan_id, got.step, got.time_s, got.total) == (77, 400, 40.0, len(ids))
    expected = {}
    reasons = {}
    for tr in deserialize_message(data, Plan).trajectories:
        if tr.vehicle_id not in wanted:
            continue
        try:
            expected[tr.vehicle_id] = conversions.trajectory_from_msg(tr)
        except ValueError as exc:
            reasons[tr.vehicle_id] = str(exc)
    assert {tr.vehicle_id: tr for tr in got.trajectories} == expected
    assert dict(got.rejected) == reasons and set(reasons) == {"empty", "mixed"}


def test_plan_decoder_rejects_truncated_bytes() -> None:
    data = serialize_message(_plan_msg(0))
    for cut in (10, 60, len(data) // 2, len(data) - 3):
        with pytest.raises(wire.WireError):
            wire.decode_plan(data[:cut], {"v0"})


def _plan(seed: int, n: int = 12):
    from dsip_ros import types as t

    rng = np.random.default_rng(seed)
    trajs = []
    for i in range(n):
        k = int(rng.integers(1, 70))
        kw = {}
        if i % 3 != 1:
            kw["headings_rad"] = rng.uniform(-3, 3, k)
        if i % 4 != 2:
            kw["speeds_mps"] = rng.uniform(0, 14, k)
        trajs.append(t.Trajectory(
            vehicle_id=f"v{i}{'é' * (i % 5)}", plan_id=2**40 + i, start_time_s=float(rng.uniform(0, 99)),
            time_step_s=0.1, points_xy_m=rng.normal(0, 50, (k, 2)), valid_until_s=120.5 + i / 3,
            source=i % 3, **kw))
    trajs.append(t.Trajectory(vehicle_id="nan", plan_id=3, start_time_s=1.0, time_step_s=0.1,
                              points_xy_m=np.array([[math.nan, 1.0], [math.inf, 2.0]]),
                              valid_until_s=7.3, source=1))
    return t.Plan(plan_id=77, step=2**33 + 4, time_s=4.05, trajectories=tuple(trajs))


@pytest.mark.parametrize(("seed", "n"), [(0, 0), (1, 1), (2, 12), (3, 40)])
def test_plan_bytes_equal_rclpy_serializer(seed: int, n: int) -> None:
    from dsip_msgs.msg import Plan

    plan = _plan(seed, n)
    theirs = serialize_message(conversions.plan_to_msg(plan))
    ours = wire.encode_plan(plan)
    assert len(ours) == len(theirs)
    # repr: NaN coordinates compare equal
    assert repr(deserialize_message(ours, Plan)) == repr(deserialize_message(theirs, Plan))
    back = wire.decode_plan(ours, {tr.vehicle_id for tr in plan.trajectories})
    assert (back.plan_id, back.step, back.time_s, back.total) == (77, 2**33 + 4, 4.05, n + 1)
    expected = conversions.plan_from_msg(deserialize_message(theirs, Plan)).trajectories
    assert repr(back.trajectories) == repr(expected)


def test_plan_encoder_refuses_bad_times_and_out_of_range_ids_with_a_reason() -> None:
    """Bad times as ``conversions.plan_to_msg`` refuses them; ids out of range too (rclpy's
    setters let them through to its C conversion)."""
    import dataclasses

    plan = _plan(4, 2)
    tr = plan.trajectories[0]

    def one(**changes):
        """The plan with its one trajectory changed."""
        return dataclasses.replace(plan, trajectories=(dataclasses.replace(tr, **changes),))

    for bad, match in (
        (dataclasses.replace(plan, time_s=-1.0), "simulation time"),
        (dataclasses.replace(plan, plan_id=-1), "uint64"),
        (one(start_time_s=math.nan), "time"),
        (one(valid_until_s=-0.5), "time"),
        (one(time_step_s=math.inf), "duration"),
        (one(source=256), "uint8"),
        (one(plan_id=2**64), "uint64"),
    ):
        with pytest.raises(ValueError, match=match):
            wire.encode_plan(bad)
        if match in ("time", "simulation time", "duration"):
            with pytest.raises(ValueError, match=match):
                conversions.plan_to_msg(bad)


def test_sumo_batch_encoding_equals_the_general_encoder_and_fast_commands_are_values() -> None:
    ids = ["a", "bé", "c.1", "d" * 13]
    general = wire.encode_commands(9, "executor_host_0", 0.9,
                                   [VehicleCommand(v, 9, MODE_SUMO, reason="controller") for v in ids])
    assert wire.encode_sumo_commands(9, "executor_host_0", 0.9, ids, "controller") == general
    decoded = wire.decode_commands(general).commands
    assert [c.vehicle_id for c in decoded] == ids and all(c.mode == MODE_SUMO for c in decoded)
    plain = VehicleCommand("x", 3, MODE_TRAJECTORY, 1.0, 2.0, 0.5, 3.0, 7, "")
    fast = wire.decode_commands(wire.encode_commands(3, "h", 0.3, [plain])).commands[0]
    assert fast == plain and hash(fast) == hash(plain) and repr(fast) == repr(plain)
    with pytest.raises(AttributeError):
        fast.x_m = 5.0   # still frozen


def test_states_without_routes_are_the_states_with_empty_routes():
    import dataclasses

    from dsip_ros import types as t
    from dsip_ros import wire

    vehicles = tuple(
        t.VehicleState(id=f"veh_{i}" * (i % 3 + 1), x_m=1.5 * i, y_m=-2.25 * i, heading_rad=0.1 * i,
                       speed_mps=0.5 * i, accel_mps2=-0.25 * i, lane_id=f"lane_{i}",
                       route_edges=tuple(f"e{j}" * (j + 1) for j in range(i % 4)), route_index=i % 2,
                       length_m=4.5, width_m=1.75)
        for i in range(7))
    data = wire.encode_states(t.StateSnapshot(step=12, time_s=1.2, step_length_s=0.1, vehicles=vehicles))
    full = wire.decode_states(data)
    light = wire.decode_states_without_routes(data)
    assert (light.step, light.time_s, light.step_length_s) == (full.step, full.time_s, full.step_length_s)
    assert light.vehicles == tuple(dataclasses.replace(v, route_edges=()) for v in full.vehicles)
    for cut in range(len(data)):                      # every truncation is a WireError, nothing else
        with pytest.raises(wire.WireError):
            wire.decode_states_without_routes(data[:cut])
