"""A fast CDR codec for the large messages of the loop: states, commands and plans.

Every step the bridge sends a VehicleStateArray (hundreds of vehicles) to each executor host and
the planner, each host sends back a VehicleCommandArray, and every 0.4 s the planner sends a Plan
(hundreds of trajectories of 64 points). Building rosidl Python message objects for these (field
setters with type checks, then C conversion) was the largest share of a step's wall time
(cProfile, docs/deployment.md), and 90-300 ms per plan (docs/planner.md), so the
nodes write and read the CDR bytes directly (``publisher.publish(bytes)`` and ``raw=True``
subscriptions). The bytes are exactly what rclpy's own serializer produces (tests compare them
with ``serialize_message`` and decode against ``deserialize_message``), so every other node
(recorder, player, tools) sees ordinary messages. Shared by sim_bridge, vehicle_agents and
planner_node.

Format: XCDR1 (``CDR_LE`` / ``CDR_BE`` encapsulation, as Fast DDS writes for rmw_fastrtps), primitive
alignment to its size counted from the end of the 4-byte encapsulation header, strings as uint32
length including the NUL terminator, sequences as uint32 count then elements. Pure; no ROS imports.

Bad input: the decoders raise ``WireError`` (a ValueError) and nothing else on any bytes, whether
random, cut short, bit-flipped or declaring lengths larger than the message; every declared
length or count is checked against the bytes left before anything is allocated for it, so the
work per message is bounded by its size (``tests/dsip_ros/test_wire_fuzz.py``).
"""

from __future__ import annotations

import functools
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from dsip_ros.types import MODE_SUMO, Plan, StateSnapshot, VehicleCommand, VehicleState

_ENCAP_LE = b"\x00\x01\x00\x00"
_NS = 1_000_000_000


class WireError(ValueError):
    """Bytes that are not a well-formed message of the expected type."""


class _Writer:
    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(_ENCAP_LE)

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += b"\x00" * pad

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def string(self, s: str) -> None:
        data = s.encode("utf-8")
        self._align(4)
        self.buf += struct.pack("<I", len(data) + 1)
        self.buf += data
        self.buf += b"\x00"

    def header(self, time_s: float, frame_id: str) -> None:
        ns = round(time_s * _NS)
        self._align(4)
        self.buf += struct.pack("<iI", ns // _NS, ns % _NS)
        self.string(frame_id)

    def pack(self, align: int, fmt: str, *values) -> None:
        self._align(align)
        self.buf += struct.pack(fmt, *values)


class _Reader:
    __slots__ = ("data", "e", "off")

    def __init__(self, data: bytes) -> None:
        if len(data) < 4 or data[0] != 0 or data[1] not in (0, 1):
            raise WireError("not a CDR-encapsulated message")
        self.data = data
        self.off = 4
        self.e = "<" if data[1] == 1 else ">"

    def _align(self, n: int) -> None:
        self.off += (-(self.off - 4)) % n

    def unpack(self, align: int, fmt: str) -> tuple:
        self._align(align)
        st = struct.Struct(self.e + fmt)
        try:
            values = st.unpack_from(self.data, self.off)
        except struct.error as exc:
            raise WireError(f"message truncated at byte {self.off}") from exc
        self.off += st.size
        return values

    def u32(self) -> int:
        return self.unpack(4, "I")[0]

    def string(self) -> str:
        n = self.u32()
        if n == 0 or self.off + n > len(self.data):
            raise WireError(f"bad string length {n} at byte {self.off}")
        raw = self.data[self.off:self.off + n - 1]
        self.off += n
        return raw.decode("utf-8", errors="replace")

    def count(self, min_element_bytes: int) -> int:
        n = self.u32()
        if n * min_element_bytes > len(self.data) - self.off:
            raise WireError(f"sequence of {n} elements does not fit in the message")
        return n

    def header(self) -> tuple[float, str]:
        sec, nsec = self.unpack(4, "iI")
        return sec + nsec / _NS, self.string()


# --- VehicleStateArray ------------------------------------------------------------------------

_U32 = struct.Struct("<I")
_5D = struct.Struct("<5d")
_IU = struct.Struct("<iI")
_2F = struct.Struct("<2f")
_STRING_CACHE: dict[str, bytes] = {}
_ZEROS = (b"", b"\x00", b"\x00\x00", b"\x00\x00\x00", b"\x00" * 4, b"\x00" * 5, b"\x00" * 6, b"\x00" * 7)


def _cdr_string(s: str) -> bytes:
    """uint32 length (with NUL) + UTF-8 + NUL; cached (ids, lanes and edges repeat every step)."""
    out = _STRING_CACHE.get(s)
    if out is None:
        data = s.encode("utf-8")
        out = _U32.pack(len(data) + 1) + data + b"\x00"
        if len(_STRING_CACHE) > 100_000:
            _STRING_CACHE.clear()
        _STRING_CACHE[s] = out
    return out


def encode_states(snapshot: StateSnapshot, frame_id: str = "map") -> bytes:
    """dsip_msgs/VehicleStateArray CDR bytes for a snapshot (as ``conversions.snapshot_to_msg``)."""
    if not (math.isfinite(snapshot.time_s) and snapshot.time_s >= 0):
        raise ValueError(f"simulation time must be finite and >= 0, got {snapshot.time_s}")
    w = _Writer()
    w.header(snapshot.time_s, frame_id)
    w.pack(8, "<Qd", snapshot.step, snapshot.step_length_s)
    w.u32(len(snapshot.vehicles))
    buf = w.buf
    zeros = _ZEROS
    cstr = _cdr_string
    for v in snapshot.vehicles:
        # the offset after the count is 4-aligned; every string starts 4-aligned
        buf += cstr(v.id)
        buf += zeros[(-(len(buf) - 4)) % 8]
        buf += _5D.pack(v.x_m, v.y_m, v.heading_rad, v.speed_mps, v.accel_mps2)
        buf += cstr(v.lane_id)
        buf += zeros[(-(len(buf) - 4)) % 4]
        buf += _IU.pack(v.route_index, len(v.route_edges))
        for e in v.route_edges:
            buf += cstr(e)
            buf += zeros[(-(len(buf) - 4)) % 4]
        buf += zeros[(-(len(buf) - 4)) % 4]
        buf += _2F.pack(v.length_m, v.width_m)
    return bytes(buf)


@dataclass(frozen=True)
class StatesHeader:
    step: int
    time_s: float
    step_length_s: float


def _states_header(r: _Reader) -> StatesHeader:
    time_s, _ = r.header()
    step, dt = r.unpack(8, "Qd")
    return StatesHeader(step=step, time_s=time_s, step_length_s=dt)


def decode_states(data: bytes) -> StateSnapshot:
    """The full snapshot from VehicleStateArray CDR bytes; raises WireError when malformed."""
    r = _Reader(data)
    head = _states_header(r)
    vehicles = []
    for _ in range(r.count(4 * 7)):
        vid = r.string()
        x, y, h, s, a = r.unpack(8, "5d")
        lane = r.string()
        ri, n_edges = r.unpack(4, "iI")
        if n_edges * 5 > len(data) - r.off:
            raise WireError(f"route of {n_edges} edges does not fit in the message")
        edges = tuple(r.string() for _ in range(n_edges))
        length, width = r.unpack(4, "2f")
        vehicles.append(VehicleState(id=vid, x_m=x, y_m=y, heading_rad=h, speed_mps=s, accel_mps2=a,
                                     lane_id=lane, route_edges=edges, route_index=ri,
                                     length_m=length, width_m=width))
    return StateSnapshot(step=head.step, time_s=head.time_s, step_length_s=head.step_length_s,
                         vehicles=tuple(vehicles))


def decode_states_without_routes(data: bytes) -> StateSnapshot:
    """The snapshot from VehicleStateArray CDR bytes with every vehicle's ``route_edges`` left
    empty (their strings skipped, not decoded): for a viewer, which draws where vehicles are, not
    where they go. Several times faster than ``decode_states`` (one pass of precompiled structs);
    raises WireError when malformed, as it does."""
    r = _Reader(data)
    head = _states_header(r)
    n = r.count(4 * 7)
    e = r.e
    u32 = struct.Struct(e + "I").unpack_from
    d5 = struct.Struct(e + "5d").unpack_from
    iu = struct.Struct(e + "iI").unpack_from
    f2 = struct.Struct(e + "2f").unpack_from
    off = r.off
    size = len(data)
    vehicles = []
    try:
        for _ in range(n):
            off += (-(off - 4)) % 4
            (ln,) = u32(data, off)
            if ln == 0 or off + 4 + ln > size:
                raise WireError(f"bad string length {ln} at byte {off}")
            vid = data[off + 4:off + 3 + ln].decode("utf-8", errors="replace")
            off += 4 + ln
            off += (-(off - 4)) % 8
            x, y, h, s, a = d5(data, off)
            off += 40
            (ln,) = u32(data, off)            # lane id (offset is 8-aligned here)
            if ln == 0 or off + 4 + ln > size:
                raise WireError(f"bad string length {ln} at byte {off}")
            lane = data[off + 4:off + 3 + ln].decode("utf-8", errors="replace")
            off += 4 + ln
            off += (-(off - 4)) % 4
            ri, n_edges = iu(data, off)
            off += 8
            if n_edges * 5 > size - off:
                raise WireError(f"route of {n_edges} edges does not fit in the message")
            for _ in range(n_edges):
                off += (-(off - 4)) % 4
                (ln,) = u32(data, off)
                if ln == 0 or off + 4 + ln > size:
                    raise WireError(f"bad string length {ln} at byte {off}")
                off += 4 + ln
            off += (-(off - 4)) % 4
            length, width = f2(data, off)
            off += 8
            vehicles.append(VehicleState(id=vid, x_m=x, y_m=y, heading_rad=h, speed_mps=s, accel_mps2=a,
                                         lane_id=lane, route_edges=(), route_index=ri,
                                         length_m=length, width_m=width))
    except struct.error as exc:
        raise WireError(f"message truncated at byte {off}") from exc
    return StateSnapshot(step=head.step, time_s=head.time_s, step_length_s=head.step_length_s,
                         vehicles=tuple(vehicles))


def decode_states_header(data: bytes) -> StatesHeader:
    """Only the step header of VehicleStateArray bytes (a subscriber that skips most steps)."""
    return _states_header(_Reader(data))


def decode_state_headings(data: bytes) -> tuple[StatesHeader, list[tuple[str, float]]]:
    """Only what an executor host needs: the step header and (id, heading) of every vehicle."""
    r = _Reader(data)
    head = _states_header(r)
    n = r.count(4 * 7)
    e = r.e
    u32 = struct.Struct(e + "I").unpack_from
    f64 = struct.Struct(e + "d").unpack_from
    off = r.off
    size = len(data)
    out = []
    try:
        for _ in range(n):
            off += (-(off - 4)) % 4
            (ln,) = u32(data, off)
            vid = data[off + 4:off + 3 + ln].decode("utf-8", errors="replace")
            off += 4 + ln
            off += (-(off - 4)) % 8
            (h,) = f64(data, off + 16)
            off += 40
            (ln,) = u32(data, off)            # lane id (offset is 8-aligned here)
            off += 4 + ln
            off += (-(off - 4)) % 4
            (n_edges,) = u32(data, off + 4)
            off += 8
            if n_edges * 5 > size - off:
                raise WireError(f"route of {n_edges} edges does not fit in the message")
            for _ in range(n_edges):
                off += (-(off - 4)) % 4
                (ln,) = u32(data, off)
                off += 4 + ln
            off += (-(off - 4)) % 4
            off += 8
            if off > size:
                raise WireError("message truncated")
            out.append((vid, h))
    except struct.error as exc:
        raise WireError(f"message truncated at byte {off}") from exc
    return head, out


# --- VehicleCommandArray ----------------------------------------------------------------------

_QB = struct.Struct("<QB")
_4DQ = struct.Struct("<4dQ")


def encode_commands(step: int, host: str, time_s: float, commands: Sequence[VehicleCommand],
                    frame_id: str = "") -> bytes:
    """dsip_msgs/VehicleCommandArray CDR bytes."""
    w = _Writer()
    w.header(time_s, frame_id)
    w.pack(8, "<Q", step)
    w.string(host)
    w.u32(len(commands))
    buf = w.buf
    zeros = _ZEROS
    cstr = _cdr_string
    for c in commands:
        buf += zeros[(-(len(buf) - 4)) % 4]
        buf += cstr(c.vehicle_id)
        buf += zeros[(-(len(buf) - 4)) % 8]
        buf += _QB.pack(c.step, c.mode)
        buf += zeros[(-(len(buf) - 4)) % 8]
        buf += _4DQ.pack(c.x_m, c.y_m, c.heading_rad, c.speed_mps, c.plan_id)
        buf += cstr(c.reason)
    return bytes(buf)


_COMMAND_FIELDS = ("vehicle_id", "step", "mode", "x_m", "y_m", "heading_rad", "speed_mps", "plan_id",
                   "reason")


def _fast_command(*values) -> VehicleCommand:
    """A VehicleCommand without the frozen-dataclass __init__ (object.__setattr__ per field).

    Same value as ``VehicleCommand(*values)`` (tests compare them); several times faster, which
    matters at 350 commands per step.
    """
    cmd = object.__new__(VehicleCommand)
    cmd.__dict__.update(zip(_COMMAND_FIELDS, values, strict=True))
    return cmd


def encode_sumo_commands(step: int, host: str, time_s: float, vehicle_ids: Sequence[str], reason: str,
                         frame_id: str = "") -> bytes:
    """The same bytes as ``encode_commands`` of MODE_SUMO commands (NaN targets, plan 0) for
    ``vehicle_ids``, without building a VehicleCommand per vehicle (non-planner controllers)."""
    w = _Writer()
    w.header(time_s, frame_id)
    w.pack(8, "<Q", step)
    w.string(host)
    w.u32(len(vehicle_ids))
    buf = w.buf
    zeros = _ZEROS
    cstr = _cdr_string
    mode_part = _QB.pack(step, MODE_SUMO)
    target_part = _4DQ.pack(math.nan, math.nan, math.nan, math.nan, 0)
    reason_part = cstr(reason)
    for vid in vehicle_ids:
        buf += zeros[(-(len(buf) - 4)) % 4]
        buf += cstr(vid)
        buf += zeros[(-(len(buf) - 4)) % 8]
        buf += mode_part
        buf += zeros[(-(len(buf) - 4)) % 8]
        buf += target_part
        buf += reason_part
    return bytes(buf)


@dataclass(frozen=True)
class CommandBatch:
    step: int
    host_id: str
    time_s: float
    commands: tuple[VehicleCommand, ...]


def _read_id(data: bytes, off: int, size: int, u32) -> tuple[str, int]:
    """A CDR string (4-aligned length incl. NUL, then bytes) at ``off``; returns it and the next offset."""
    off += (-(off - 4)) % 4
    (ln,) = u32(data, off)
    if ln == 0 or off + 4 + ln > size:
        raise WireError(f"bad string length {ln} at byte {off}")
    return data[off + 4:off + 3 + ln].decode("utf-8", errors="replace"), off + 4 + ln


def decode_commands(data: bytes) -> CommandBatch:
    """VehicleCommandArray CDR bytes -> CommandBatch; raises WireError when malformed."""
    r = _Reader(data)
    time_s, _ = r.header()
    (step,) = r.unpack(8, "Q")
    host = r.string()
    n = r.count(4 + 8 + 1 + 40 + 4)
    e = r.e
    u32 = struct.Struct(e + "I").unpack_from
    qb = struct.Struct(e + "QB").unpack_from
    dq = struct.Struct(e + "4dQ").unpack_from
    off = r.off
    size = len(data)
    cmds = []
    try:
        for _ in range(n):
            vid, off = _read_id(data, off, size, u32)
            off += (-(off - 4)) % 8
            cstep, mode = qb(data, off)
            off += 9
            off += (-(off - 4)) % 8
            x, y, h, sp, plan_id = dq(data, off)
            off += 40
            (ln,) = u32(data, off)
            if ln == 0 or off + 4 + ln > size:
                raise WireError(f"bad string length {ln} at byte {off}")
            reason = data[off + 4:off + 3 + ln].decode("utf-8", errors="replace") if ln > 1 else ""
            off += 4 + ln
            cmds.append(_fast_command(vid, cstep, mode, x, y, h, sp, plan_id, reason))
    except struct.error as exc:
        raise WireError(f"message truncated at byte {off}") from exc
    return CommandBatch(step=step, host_id=host, time_s=time_s, commands=tuple(cmds))


# --- Plan (read only the trajectories a host owns) --------------------------------------------

# TrajectoryPoint: float64 x, float64 y, bool has_heading, float64 heading, bool has_speed, float64 speed
# -> 48 bytes per point once the first x is 8-aligned (every field lands on the same offsets:
# x 0, y 8, has_heading 16, heading 24, has_speed 32, speed 40).


# --- Plan -------------------------------------------------------------------------------------

_TT = struct.Struct("<iIiI")
_T = struct.Struct("<iI")


@functools.cache
def _point_dtype():
    """One TrajectoryPoint (x, y, has_heading, heading, has_speed, speed): 48 bytes, each float64
    8-aligned (a point sequence starts 8-aligned, and 48 keeps the next point so)."""
    import numpy as np

    return np.dtype({"names": ["x", "y", "has_heading", "heading", "has_speed", "speed"],
                     "formats": ["<f8", "<f8", "u1", "<f8", "u1", "<f8"],
                     "offsets": [0, 8, 16, 24, 32, 40], "itemsize": 48})


def _sec_ns(value_s: float, what: str) -> tuple[int, int]:
    """(sec, nanosec) as ``conversions.time_to_msg`` / ``duration_to_msg`` round them."""
    if not math.isfinite(value_s) or value_s < 0:
        raise ValueError(f"{what} must be finite and >= 0, got {value_s}")
    ns = round(value_s * _NS)
    return ns // _NS, ns % _NS


def encode_plan(plan: Plan, frame_id: str = "map", signature: bytes = b"") -> bytes:
    """dsip_msgs/Plan CDR bytes for a plan (as ``serialize_message(conversions.plan_to_msg(plan))``),
    with ``signature`` in its signature field (empty: unsigned; ``dsip_ros.signing`` signs the bytes).

    rclpy built a message object per point and then serialized them: at 8-lane MaxD (410
    trajectories of 64 points) 100-170 ms per plan on the 2-core box, which the lockstep cycle
    and, in realtime, the plan's way to the executors paid after every query. Here the points of a
    trajectory are one numpy block. Raises ValueError where ``plan_to_msg`` would (a negative or
    non-finite time) and for a source or id out of range (which rclpy's setters let through)."""
    import numpy as np

    if not (math.isfinite(plan.time_s) and plan.time_s >= 0):
        raise ValueError(f"simulation time must be finite and >= 0, got {plan.time_s}")
    w = _Writer()
    w.header(plan.time_s, frame_id)
    try:
        w.pack(8, "<QQ", plan.plan_id, plan.step)
    except struct.error as exc:
        raise ValueError(f"plan id {plan.plan_id} and step {plan.step} must be uint64") from exc
    w.u32(len(signature))
    w.buf += signature
    w.u32(len(plan.trajectories))
    buf = w.buf
    zeros = _ZEROS
    cstr = _cdr_string
    dtype = _point_dtype()
    for tr in plan.trajectories:
        if not 0 <= tr.source <= 255:
            raise ValueError(f"trajectory of {tr.vehicle_id!r}: source {tr.source} is not a uint8")
        buf += zeros[(-(len(buf) - 4)) % 4]
        buf += cstr(tr.vehicle_id)
        buf += zeros[(-(len(buf) - 4)) % 8]
        try:
            buf += _QB.pack(tr.plan_id, tr.source)
        except struct.error as exc:
            raise ValueError(f"trajectory of {tr.vehicle_id!r}: plan id {tr.plan_id} is not a uint64"
                             ) from exc
        buf += zeros[(-(len(buf) - 4)) % 4]
        buf += _TT.pack(*_sec_ns(tr.start_time_s, "simulation time"), *_sec_ns(tr.time_step_s, "duration"))
        xy = np.asarray(tr.points_xy_m, dtype=float)
        n = len(xy)
        buf += _U32.pack(n)
        if n:
            buf += zeros[(-(len(buf) - 4)) % 8]
            pts = np.zeros(n, dtype)
            pts["x"], pts["y"] = xy[:, 0], xy[:, 1]
            if tr.headings_rad is not None:
                pts["has_heading"], pts["heading"] = 1, tr.headings_rad
            if tr.speeds_mps is not None:
                pts["has_speed"], pts["speed"] = 1, tr.speeds_mps
            buf += pts.tobytes()
        buf += zeros[(-(len(buf) - 4)) % 4]
        buf += _T.pack(*_sec_ns(tr.valid_until_s, "simulation time"))
    return bytes(buf)


@dataclass(frozen=True)
class PlanTrajectories:
    plan_id: int
    step: int
    time_s: float
    trajectories: tuple          # Trajectory values of the wanted vehicles
    rejected: tuple[tuple[str, str], ...]   # (vehicle id, why) of wanted but malformed trajectories
    total: int                   # trajectories in the plan
    # when the plan takes effect: the earliest start time of all its trajectories (wanted or not),
    # the header's time for a plan without any
    start_time_s: float
    signature: bytes = b""       # the plan's signature field (empty: unsigned)


def decode_plan(data: bytes, wanted) -> PlanTrajectories:
    """The trajectories of the vehicles in ``wanted`` (a set or anything with ``in``) from Plan bytes.

    The others are skipped without decoding their points. A wanted trajectory that
    ``conversions.trajectory_from_msg`` would refuse (no points, heading/speed set on some points
    only) is returned in ``rejected`` with the same reason. Raises WireError when the bytes are broken.
    """
    import numpy as np

    from dsip_ros.types import Trajectory

    r = _Reader(data)
    time_s, _ = r.header()
    plan_id, step = r.unpack(8, "QQ")
    n_sig = r.count(1)
    signature = bytes(data[r.off:r.off + n_sig])
    r.off += n_sig
    n = r.count(4 + 8 + 1 + 16 + 4 + 8)
    e = r.e
    u32 = struct.Struct(e + "I").unpack_from
    qb = struct.Struct(e + "QB").unpack_from
    tt = struct.Struct(e + "iIiI").unpack_from
    t2 = struct.Struct(e + "iI").unpack_from
    f8 = np.dtype(e + "f8")
    off = r.off
    size = len(data)
    out = []
    rejected = []
    start_s = math.inf
    try:
        for _ in range(n):
            vid, off = _read_id(data, off, size, u32)
            off += (-(off - 4)) % 8
            # plan id and source in one read: a message cut right after the plan id must fail as
            # truncated (indexing the source byte would raise IndexError past the end)
            tplan, source = qb(data, off)
            off += 9
            off += (-(off - 4)) % 4
            s_sec, s_ns, d_sec, d_ns = tt(data, off)
            start_s = min(start_s, s_sec + s_ns / _NS)
            off += 16
            (n_pts,) = u32(data, off)
            off += 4
            if n_pts:
                off += (-(off - 4)) % 8
            end = off + 48 * n_pts
            if end > size:
                raise WireError(f"trajectory of {vid!r} with {n_pts} points does not fit in the message")
            pts_off = off
            off = end
            off += (-(off - 4)) % 4
            v_sec, v_ns = t2(data, off)
            off += 8
            if vid not in wanted:
                continue
            if n_pts == 0:
                rejected.append((vid, f"trajectory of {vid!r} (plan {tplan}) has no points"))
                continue
            # one (n, 6) float64 view of the points; the two bool flags sit at bytes 16 and 32 of each
            # 48-byte point (inside the 8-byte slots the view reads as "flag" columns 2 and 4)
            values = np.frombuffer(data, dtype=f8, count=6 * n_pts, offset=pts_off).reshape(n_pts, 6)
            flags = np.frombuffer(data, dtype=np.uint8, count=48 * n_pts, offset=pts_off).reshape(n_pts, 48)
            flags = flags[:, 16::16][:, :2]
            if n_pts > 1 and not (flags == flags[0]).all():
                rejected.append((vid, f"trajectory of {vid!r} (plan {tplan}) sets heading/speed on some "
                                      "points only"))
                continue
            out.append(Trajectory(
                vehicle_id=vid, plan_id=tplan, start_time_s=s_sec + s_ns / _NS,
                time_step_s=d_sec + d_ns / _NS, points_xy_m=values[:, :2],
                valid_until_s=v_sec + v_ns / _NS, source=source,
                headings_rad=values[:, 3] if flags[0, 0] else None,
                speeds_mps=values[:, 5] if flags[0, 1] else None,
            ))
    except struct.error as exc:
        raise WireError(f"message truncated at byte {off}") from exc
    return PlanTrajectories(plan_id=plan_id, step=step, time_s=time_s, trajectories=tuple(out),
                            rejected=tuple(rejected), total=n,
                            start_time_s=start_s if n else time_s, signature=signature)
