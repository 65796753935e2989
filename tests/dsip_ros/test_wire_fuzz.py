"""Bad bytes at the CDR boundary (``dsip_ros.wire``): random, cut short, bit-flipped, with huge
declared lengths, or a message of another type. Every decoder either decodes or raises WireError;
nothing else escapes, memory stays proportional to the message (never to a declared length) and
each input returns within the time limit. Intact encodings decode to what was encoded."""

from __future__ import annotations

import tracemalloc

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from dsip_ros import wire
from dsip_ros.types import Plan, StateSnapshot, Trajectory, VehicleCommand, VehicleState
from tests.helpers.fuzz import ci_settings, run_check

UINT64 = st.integers(0, 2**64 - 1)
ANY_FLOAT = st.floats()                     # NaN, +-inf, huge and tiny values included
TEXT = st.text(max_size=10)
TIME_S = st.floats(0, 1e9)                  # what a header stamp holds (int32 seconds)


class _Everything:
    """``wanted`` of decode_plan that wants every vehicle (all points decoded)."""

    def __contains__(self, item: object) -> bool:
        return True


def _points(n: int):
    return st.lists(st.tuples(ANY_FLOAT, ANY_FLOAT), min_size=n, max_size=n).map(
        lambda p: np.array(p, dtype=float).reshape(-1, 2))


@st.composite
def _trajectory(draw) -> Trajectory:
    n = draw(st.integers(0, 5))
    optional = st.none() | st.lists(ANY_FLOAT, min_size=n, max_size=n).map(np.array)
    return Trajectory(vehicle_id=draw(TEXT), plan_id=draw(UINT64), start_time_s=draw(TIME_S),
                      time_step_s=draw(st.floats(0, 10)), points_xy_m=draw(_points(n)),
                      valid_until_s=draw(TIME_S), source=draw(st.integers(0, 255)),
                      headings_rad=draw(optional), speeds_mps=draw(optional))


VEHICLE = st.builds(
    VehicleState, id=TEXT, x_m=ANY_FLOAT, y_m=ANY_FLOAT, heading_rad=ANY_FLOAT, speed_mps=ANY_FLOAT,
    accel_mps2=ANY_FLOAT, lane_id=TEXT, route_edges=st.lists(TEXT, max_size=4).map(tuple),
    route_index=st.integers(-(2**31), 2**31 - 1), length_m=st.floats(width=32), width_m=st.floats(width=32))
SNAPSHOT = st.builds(StateSnapshot, step=UINT64, time_s=TIME_S, step_length_s=ANY_FLOAT,
                     vehicles=st.lists(VEHICLE, max_size=6).map(tuple))
COMMAND = st.builds(VehicleCommand, vehicle_id=TEXT, step=UINT64, mode=st.integers(0, 255), x_m=ANY_FLOAT,
                    y_m=ANY_FLOAT, heading_rad=ANY_FLOAT, speed_mps=ANY_FLOAT, plan_id=UINT64, reason=TEXT)
PLAN = st.builds(Plan, plan_id=UINT64, step=UINT64, time_s=TIME_S,
                 trajectories=st.lists(_trajectory(), max_size=5).map(tuple))

ENCODED = {
    "states": SNAPSHOT.map(lambda s: (s, wire.encode_states(s))),
    "commands": st.tuples(UINT64, TEXT, TIME_S, st.lists(COMMAND, max_size=6)).map(
        lambda a: (a, wire.encode_commands(*a))),
    "plan": PLAN.map(lambda p: (p, wire.encode_plan(p))),
}
MUTATIONS = ("intact", "cut", "flip", "length", "random", "tail", "big_endian")


@st.composite
def wire_inputs(draw) -> tuple[str, str, object, bytes]:
    """(message kind, mutation, the encoded value, the bytes a decoder gets)."""
    kind = draw(st.sampled_from(sorted(ENCODED)))
    value, good = draw(ENCODED[kind])
    how = draw(st.sampled_from(MUTATIONS))
    data = bytearray(good)
    if how == "cut":
        data = data[:draw(st.integers(0, len(good) - 1))]
    elif how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            data[draw(st.integers(0, len(data) - 1))] ^= 1 << draw(st.integers(0, 7))
    elif how == "length":
        # a declared length or count (every one is a 4-aligned uint32) replaced by a huge or odd one
        pos = draw(st.integers(4, len(data) - 4)) & ~3
        n = draw(st.sampled_from([0, 1, 2**31 - 1, 2**31, 2**32 - 1, len(data), len(data) + 1])
                 | st.integers(0, 2**32 - 1))
        data[pos:pos + 4] = n.to_bytes(4, draw(st.sampled_from(["little", "big"])))
    elif how == "random":
        head = draw(st.sampled_from([b"", b"\x00\x01\x00\x00", b"\x00\x00\x00\x00"]))
        data = bytearray(head + draw(st.binary(max_size=300)))
    elif how == "tail":
        data += draw(st.binary(min_size=1, max_size=64))
    elif how == "big_endian":
        data[1] = 0
    return kind, how, value, bytes(data)


DECODERS = {
    "decode_states": wire.decode_states,
    "decode_states_header": wire.decode_states_header,
    "decode_state_headings": wire.decode_state_headings,
    "decode_commands": wire.decode_commands,
    "decode_plan(all)": lambda d: wire.decode_plan(d, _Everything()),
    "decode_plan(none)": lambda d: wire.decode_plan(d, ()),
}
OWN = {"states": ("decode_states", "decode_states_header", "decode_state_headings"),
       "commands": ("decode_commands",), "plan": ("decode_plan(all)", "decode_plan(none)")}
# peak memory of one decode: Python objects cost a few hundred bytes per field at most
MEMORY_PER_BYTE = 200
MEMORY_SLACK_BYTES = 1 << 20


def _same_values(kind: str, value, decoded) -> bool:
    """An intact encoding decodes to what was encoded (repr: NaN equals NaN; lengths are float32)."""
    if kind == "states":
        return repr([(v.id, v.x_m, v.y_m, v.heading_rad, v.lane_id, v.route_edges, v.route_index)
                     for v in value.vehicles]) == repr([(v.id, v.x_m, v.y_m, v.heading_rad, v.lane_id,
                                                         v.route_edges, v.route_index)
                                                        for v in decoded.vehicles])
    if kind == "commands":
        return repr(tuple(value[3])) == repr(decoded.commands) and decoded.host_id == value[1]
    return decoded.total == len(value.trajectories) and all(
        repr(a.points_xy_m.tolist()) == repr(b.points_xy_m.tolist())
        for a, b in zip([t for t in value.trajectories if t.num_points], decoded.trajectories, strict=True))


def check_wire(case: tuple[str, str, object, bytes]) -> list[str]:
    kind, how, value, data = case
    outcomes = []
    tracemalloc.start()
    try:
        for name, decode in DECODERS.items():
            tracemalloc.reset_peak()
            before = tracemalloc.get_traced_memory()[0]
            try:
                decoded = decode(data)
            except wire.WireError:
                outcomes.append(f"{name}: WireError")
                assert not (how == "intact" and name in OWN[kind]), f"{name} refused an intact {kind} message"
                continue
            finally:
                peak = tracemalloc.get_traced_memory()[1] - before
                assert peak <= MEMORY_PER_BYTE * len(data) + MEMORY_SLACK_BYTES, (
                    f"{name} allocated {peak} bytes for a message of {len(data)}")
            outcomes.append(f"{name}: decoded")
            if how == "intact" and name == OWN[kind][0]:
                assert _same_values(kind, value, decoded), f"{name} changed the values of an intact message"
    finally:
        tracemalloc.stop()
    return outcomes


STRATEGY = wire_inputs()


@ci_settings(max_examples=400)
@given(STRATEGY)
def test_every_decoder_decodes_or_raises_wire_error(case) -> None:
    run_check(check_wire, case)


def test_a_plan_cut_right_after_a_plan_id_is_a_wire_error_not_an_index_error() -> None:
    """The source byte of a trajectory follows its uint64 plan id: a message ending between them
    used to raise IndexError out of decode_plan (and out of the executor host's plan callback).
    The first trajectory is long so that the trajectory count still fits in what is left."""
    import contextlib
    import struct

    def traj(vid: str, plan_id: int, n: int) -> Trajectory:
        return Trajectory(vehicle_id=vid, plan_id=plan_id, start_time_s=1.0, time_step_s=0.1,
                          points_xy_m=np.zeros((n, 2)), valid_until_s=2.0, source=1)

    plan = Plan(plan_id=1, step=2, time_s=0.5, trajectories=(traj("a", 7, 10), traj("v", 3, 1)))
    data = wire.encode_plan(plan)
    at = data.index(struct.pack("<QB", 3, 1))      # the second trajectory's plan id, then its source
    for cut in (at + 8, *range(len(data))):
        for wanted in ({"v"}, ()):
            with contextlib.suppress(wire.WireError):
                wire.decode_plan(data[:cut], wanted)
