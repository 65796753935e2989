"""Bad commands at the bridge's boundary: the path a VehicleCommandArray takes in the bridge node
(``wire.decode_commands`` -> ``StepTracker`` -> ``SumoSession.apply_command`` for every command,
then the vehicles left without one released to SUMO), driven with random arrays over a few steps
of a real SumoSession on a stand-in SUMO module (no simulation). Commands with NaN/inf/huge
targets, unknown, departed or empty ids, bad modes, wrong steps, duplicates, arrays from unknown
hosts or for other steps, and unreadable bytes: each is rejected with a counted reason, nothing
raises, and what is applied passed every check (one command per vehicle and step)."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from types import SimpleNamespace

from hypothesis import given
from hypothesis import strategies as st

from dsip_ros import wire
from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, IntersectionMap, LaneShape, VehicleCommand
from sim_bridge import validation as v
from sim_bridge.lockstep import StepTracker, plan_header_from_cdr
from sim_bridge.scenario import ScenarioFiles, ScenarioSpec
from sim_bridge.session import SumoSession
from tests.helpers.fuzz import ci_settings, run_check
from vehicle_agents.assignment import host_id

BOUNDS = (-200.0, -200.0, 200.0, 200.0)
REFUSED_PREFIX = "refuse"     # the stand-in SUMO raises on moveToXY of these vehicles
ANY_FLOAT = st.floats()
EXTREME = st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 5e-324, 2.0**53])
UINT64 = st.integers(0, 2**64 - 1)


class FakeSumo:
    """What SumoSession calls of libsumo: vehicles that stand still at fixed positions, each
    inserted at step 1 and leaving after its ``arrive_after`` steps; records what it was told."""

    def __init__(self, vehicles: dict[str, tuple[float, float, int]]) -> None:
        self.vehicles = vehicles
        self.k = 0
        self.moves: list[tuple[str, float, float]] = []
        self.released: list[str] = []
        self.constants = SimpleNamespace(VAR_POSITION=0x42, VAR_ANGLE=0x43, VAR_SPEED=0x40,
                                         VAR_ACCELERATION=0x72, VAR_LANE_ID=0x51, VAR_ROUTE_INDEX=0x69,
                                         INVALID_DOUBLE_VALUE=-1073741824.0)
        self.simulation = SimpleNamespace(getDepartedIDList=self._departed, getArrivedIDList=self._arrived,
                                          getCollisions=list, getPendingVehicles=list)
        self.vehicle = SimpleNamespace(
            subscribe=lambda vid, var_ids: None, getRoute=lambda vid: ("w", "e"),
            getLength=lambda vid: 5.0, getWidth=lambda vid: 1.8,
            getAllSubscriptionResults=self._results, getIDList=self._active,
            setLaneChangeMode=lambda vid, mode: None, setSpeed=lambda vid, speed: None,
            setTau=lambda vid, tau: None, setMinGap=lambda vid, gap: None,
            setPreviousSpeed=lambda vid, speed: self.released.append(vid), moveToXY=self._move)

    def start(self, cmd) -> None:
        pass

    def close(self) -> None:
        pass

    def simulationStep(self) -> None:
        self.k += 1

    def _active(self) -> list[str]:
        return [vid for vid, (_, _, arrive) in self.vehicles.items() if self.k <= arrive]

    def _departed(self) -> list[str]:
        return self._active() if self.k == 1 else []

    def _arrived(self) -> list[str]:
        return [vid for vid, (_, _, arrive) in self.vehicles.items() if arrive == self.k - 1]

    def _results(self) -> dict:
        c = self.constants
        return {vid: {c.VAR_POSITION: self.vehicles[vid][:2], c.VAR_ANGLE: 90.0, c.VAR_SPEED: 10.0,
                      c.VAR_ACCELERATION: 0.0, c.VAR_LANE_ID: "w_0", c.VAR_ROUTE_INDEX: 0}
                for vid in self._active()}

    def _move(self, vid, edge, lane, x, y, angle, keep_route, threshold) -> None:
        if vid.startswith(REFUSED_PREFIX):
            raise RuntimeError(f"vehicle {vid} refused")
        self.moves.append((vid, x, y))


def fake_session(sumo: FakeSumo) -> SumoSession:
    files = ScenarioFiles(net_file=Path("unused.net.xml"), route_file=Path("unused.rou.xml"),
                          additional_files=(), spec=ScenarioSpec(controller="dsip"))
    session = SumoSession(files, sumo=sumo)  # type: ignore[arg-type]
    lane = LaneShape("w_0", "w", 0, 3.2, 13.89, ((-200.0, 0.0), (200.0, 0.0)))
    session._map = IntersectionMap("fake", (lane,), (("w", ("w_0",)),), BOUNDS)
    return session


# --- inputs -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class CommandSpec:
    """One command; ``step_offset`` from the step the bridge expects; ``relative``: the target is
    the vehicle's own position plus (x, y) (a plausible move), else (x, y) as they are."""

    vehicle: str
    step_offset: int | None     # None: ``step`` is taken as it is
    step: int
    mode: int
    x: float
    y: float
    heading: float
    speed: float
    relative: bool


@dataclass(frozen=True)
class ArraySpec:
    host: str
    step_offset: int | None
    step: int
    commands: tuple[CommandSpec, ...]
    damage: tuple[str, int, int]    # ("none" | "cut" | "flip", position, bit)


VEHICLE_IDS = ("a", "b.1", "c_2", f"{REFUSED_PREFIX}.3", "gone")   # "gone" leaves after step 1
OTHER_IDS = st.sampled_from(["", "ghost", " a", "a\x00", "A"]) | st.text(max_size=6)
OFFSET = st.sampled_from([0, 0, 0, 0, -1, 1, None])

ANY_COMMAND = st.builds(
    CommandSpec, vehicle=st.sampled_from(VEHICLE_IDS) | OTHER_IDS, step_offset=OFFSET, step=UINT64,
    mode=st.sampled_from([MODE_TRAJECTORY, MODE_TRAJECTORY, MODE_SUMO]) | st.integers(0, 255),
    x=st.floats(-3, 3) | ANY_FLOAT | EXTREME, y=st.floats(-3, 3) | ANY_FLOAT | EXTREME,
    heading=st.just(math.nan) | st.floats(-4, 4) | ANY_FLOAT | EXTREME,
    speed=st.just(math.nan) | ANY_FLOAT | EXTREME, relative=st.booleans())
# what a host sends: for the right step, a short move (so that duplicates of good commands are common)
GOOD_COMMAND = st.builds(
    CommandSpec, vehicle=st.sampled_from(VEHICLE_IDS), step_offset=st.just(0), step=st.just(0),
    mode=st.sampled_from([MODE_TRAJECTORY, MODE_TRAJECTORY, MODE_SUMO]), x=st.floats(-3, 3),
    y=st.floats(-3, 3), heading=st.just(math.nan) | st.floats(-4, 4),
    speed=st.just(math.nan) | st.floats(0, 20), relative=st.just(True))


@st.composite
def _one_fault(draw) -> CommandSpec:
    """A good command with one thing wrong: each of the bridge's reasons gets inputs of its own."""
    cmd = draw(GOOD_COMMAND)
    fault = draw(st.sampled_from(["x", "y", "heading", "speed", "mode", "step", "vehicle", "far"]))
    traj = MODE_TRAJECTORY
    if fault in ("x", "y"):
        return replace(cmd, mode=traj, relative=draw(st.booleans()), **{fault: draw(EXTREME | ANY_FLOAT)})
    if fault in ("heading", "speed"):
        return replace(cmd, mode=traj, **{fault: draw(st.sampled_from([math.inf, -math.inf]))})
    if fault == "mode":
        return replace(cmd, mode=draw(st.integers(2, 255)))
    if fault == "step":
        return replace(cmd, step_offset=draw(st.sampled_from([-1, 1, None])), step=draw(UINT64))
    if fault == "vehicle":
        return replace(cmd, vehicle=draw(OTHER_IDS | st.just("gone")))
    # a jump too far for one step, or off the map
    return replace(cmd, mode=traj, x=draw(st.floats(6, 1000) | st.floats(-1000, -6)))


COMMAND = st.one_of(GOOD_COMMAND, _one_fault(), ANY_COMMAND)


@st.composite
def bridge_inputs(draw) -> tuple[int, dict, tuple[tuple[ArraySpec, ...], ...]]:
    """(hosts, vehicles {id: (x, y, last step)}, the arrays sent after each of 1-3 steps)."""
    hosts = draw(st.integers(1, 3))
    pos = st.floats(-190, 190)
    vehicles = {vid: (draw(pos), draw(pos), 1 if vid == "gone" else 99) for vid in VEHICLE_IDS}
    host_names = [host_id(i) for i in range(hosts)]
    array = st.builds(
        ArraySpec, host=st.sampled_from(host_names) | st.sampled_from(["intruder", "", host_id(hosts)]),
        step_offset=st.just(0) | OFFSET, step=UINT64, commands=st.lists(COMMAND, max_size=8).map(tuple),
        damage=st.tuples(st.sampled_from(["none"] * 6 + ["cut", "flip"]), st.integers(0, 10**6),
                         st.integers(0, 7)))
    steps = draw(st.lists(st.lists(array, max_size=4).map(tuple), min_size=1, max_size=3).map(tuple))
    return hosts, vehicles, steps


def _step(offset: int | None, raw: int, expected: int) -> int:
    return raw if offset is None else max(expected + offset, 0)


def _encode(spec: ArraySpec, expected: int, positions: dict[str, tuple[float, float]]) -> bytes:
    cmds = []
    for c in spec.commands:
        x, y = c.x, c.y
        if c.relative and c.vehicle in positions:
            x, y = positions[c.vehicle][0] + x, positions[c.vehicle][1] + y
        cmds.append(VehicleCommand(c.vehicle, _step(c.step_offset, c.step, expected), c.mode, x, y,
                                   c.heading, c.speed))
    data = bytearray(wire.encode_commands(_step(spec.step_offset, spec.step, expected), spec.host, 0.1, cmds))
    how, pos, bit = spec.damage
    if how == "cut":
        data = data[:pos % len(data)]
    elif how == "flip":
        data[pos % len(data)] ^= 1 << bit
    return bytes(data)


# --- the check --------------------------------------------------------------------------------

LOCKSTEP_COUNTERS = ("late_arrays", "duplicate_arrays", "unknown_host_arrays")


def check_bridge(case) -> list[str]:
    hosts, vehicles, steps = case
    sumo = FakeSumo(vehicles)
    outcomes: list[str] = []
    rejected = 0
    with fake_session(sumo) as session:
        limits = session._limits
        tracker = StepTracker(hosts)
        for arrays in steps:
            result = session.step()
            positions = {x.id: (x.x_m, x.y_m) for x in result.snapshot.vehicles}
            expected = session.next_step_index
            tracker.begin(expected, list(positions), None)
            before = {name: getattr(tracker.stats, name) for name in LOCKSTEP_COUNTERS}
            for spec in arrays:
                try:
                    batch = wire.decode_commands(_encode(spec, expected, positions))
                except wire.WireError:
                    outcomes.append("array: bad_message")
                    continue
                tracker.on_commands(batch.step, batch.host_id, batch.commands)
            for name in LOCKSTEP_COUNTERS:
                outcomes += [f"array: {name}"] * (getattr(tracker.stats, name) - before[name])
            outcome = tracker.finish(timed_out=False)
            moves_before = len(sumo.moves)
            applied: dict[str, VehicleCommand] = {}
            for cmd in outcome.commands:
                res = session.apply_command(cmd)
                if res.accepted:
                    assert cmd.vehicle_id not in applied, f"two commands applied to {cmd.vehicle_id!r}"
                    applied[cmd.vehicle_id] = cmd
                    outcomes.append("command: applied")
                else:
                    assert res.reason in v.REASONS and res.detail, res
                    rejected += 1
                    outcomes.append(f"command: {res.reason}")
            for vid in outcome.released_vehicles:
                res = session.apply_command(VehicleCommand(vid, outcome.step, MODE_SUMO, reason="no_command"))
                rejected += not res.accepted
                outcomes.append("released" if res.accepted else f"release: {res.reason}")
            # what was applied passed every check
            for vid, cmd in applied.items():
                assert vid in positions and cmd.step == expected and cmd.mode in (MODE_TRAJECTORY, MODE_SUMO)
                if cmd.mode == MODE_TRAJECTORY:
                    assert math.isfinite(cmd.x_m) and math.isfinite(cmd.y_m)
                    assert math.dist((cmd.x_m, cmd.y_m), positions[vid]) <= limits.max_step_displacement_m
                    assert not vid.startswith(REFUSED_PREFIX)
            trajectory = [(vid, c.x_m, c.y_m) for vid, c in applied.items() if c.mode == MODE_TRAJECTORY]
            assert sumo.moves[moves_before:] == trajectory
        assert session.rejections.total == rejected
        session.step()                    # and the session goes on
    return outcomes


STRATEGY = bridge_inputs()


@ci_settings(max_examples=250)
@given(STRATEGY)
def test_bad_commands_are_rejected_with_a_counted_reason_and_the_session_goes_on(case) -> None:
    run_check(check_bridge, case)


def test_a_second_command_for_a_vehicle_in_one_step_is_a_counted_duplicate() -> None:
    """Two commands for one vehicle in one step (its own host and a second array naming it, or
    one array naming it twice) used to be applied both, the last one winning."""
    sumo = FakeSumo({"a": (10.0, 0.0, 99)})
    with fake_session(sumo) as session:
        session.step()
        step = session.next_step_index
        first = session.apply_command(VehicleCommand("a", step, MODE_TRAJECTORY, 11.0, 0.0, 0.0, 10.0))
        second = session.apply_command(VehicleCommand("a", step, MODE_TRAJECTORY, 9.0, 0.0, 0.0, 10.0))
        release = session.apply_command(VehicleCommand("a", step, MODE_SUMO, reason="no_command"))
        assert first.accepted and (second.reason, release.reason) == (v.REASON_DUPLICATE,) * 2
        assert sumo.moves == [("a", 11.0, 0.0)]
        assert session.metrics_summary()["rejections_by_reason"][v.REASON_DUPLICATE] == 2
        session.step()                     # the next step takes a command again
        assert session.apply_command(VehicleCommand("a", step + 1, MODE_TRAJECTORY, 12.0, 0.0)).accepted
        # a command SUMO refused was not applied: another one for the vehicle may still be
    sumo = FakeSumo({f"{REFUSED_PREFIX}.1": (10.0, 0.0, 99)})
    with fake_session(sumo) as session:
        session.step()
        vid, step = f"{REFUSED_PREFIX}.1", session.next_step_index
        assert session.apply_command(VehicleCommand(vid, step, MODE_TRAJECTORY, 11.0, 0.0)).reason == (
            v.REASON_SUMO_REFUSED)
        assert session.apply_command(VehicleCommand(vid, step, MODE_SUMO)).accepted


@ci_settings(max_examples=200)
@given(st.binary(max_size=64) | st.binary(max_size=40).map(lambda b: b"\x00\x01\x00\x00" + b))
def test_the_bridge_reads_a_plan_header_or_raises_value_error(data: bytes) -> None:
    try:
        plan_id, step = plan_header_from_cdr(data)
    except ValueError:
        return
    assert 0 <= plan_id < 2**64 and 0 <= step < 2**64
