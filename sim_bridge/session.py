"""``SumoSession``: one libsumo simulation, stepped by its owner (the bridge node or ``run_offline``).

libsumo holds one simulation per process, so a process may have one started session at a time.

Steps and commands: ``step_index`` counts completed steps; the snapshot of ``step()`` has
``step == step_index`` and ``time_s == step_index * step_length``. A command says which step it is
for: the next one, ``next_step_index`` (= ``step_index + 1``); its target is where the vehicle should
be after that step. ``apply_command`` validates it (``sim_bridge.validation``) and, when accepted,
calls ``vehicle.moveToXY(id, "", -1, x, y, angle, keepRoute=3, matchThreshold=...)``:
keepRoute bit 0 keeps the vehicle on its own route, bit 1 places it at the exact position (lateral
offset included); SUMO derives its speed from the displacement. Managed vehicles get lane-change
mode 0 (SUMO must not change lanes under the planner) and KEEP SUMO's default speed mode 31, so
that a step without a command falls back to safe car-following; MODE_SUMO restores the default
lane-change mode and releases any speed override (``setSpeed(id, -1)``).

Signal controllers decided in Python (max-pressure, the learned ones): the session owns their
``SignalController`` and steps it with every snapshot; a changed signal state is set with
``trafficlight.setRedYellowGreenState`` and holds from the next step on.
"""

from __future__ import annotations

import logging
import math
import re
import shutil
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType

from dsip_ros.geometry import heading_rad_to_sumo_deg, sumo_deg_to_heading_rad
from dsip_ros.types import MODE_SUMO, IntersectionMap, StateSnapshot, VehicleCommand, VehicleState
from sim_bridge.errors import SessionError
from sim_bridge.netmap import load_intersection_map
from sim_bridge.scenario import JUNCTION_ID, RUNTIME_SIGNALS, ScenarioFiles
from sim_bridge.signals.core import MovementObservation, SignalController
from sim_bridge.validation import (
    REASON_SUMO_REFUSED,
    RejectionCounter,
    ValidationLimits,
    Verdict,
    validate_command,
)

log = logging.getLogger(__name__)

_ACTIVE_SESSION: SumoSession | None = None

DEFAULT_LANE_CHANGE_MODE = 0b011001010101   # SUMO's default (1621)
MANAGED_LANE_CHANGE_MODE = 0
# car-following of released (planner-driven before) vehicles; planner_node.intake.handover plans with
# the same two numbers (SUMO_TAU_S, SUMO_MIN_GAP_M), so that it releases a vehicle only where they do not
# brake it hard
RELEASED_TAU_S = 0.1                          # = the step length: SUMO's shortest collision-free headway
RELEASED_MIN_GAP_M = 1.5                      # the planner's clearance
KEEP_ROUTE_EXACT = 3
MATCH_THRESHOLD_M = 10.0
_EMERGENCY_RE = re.compile(r"performs emergency braking")
_COLLISION_RE = re.compile(r"collision with vehicle", re.IGNORECASE)


@dataclass(frozen=True)
class SumoWarnings:
    """Warnings SUMO itself issued during one step."""

    emergency_braking: int = 0
    collisions: int = 0   # new colliding pairs (a pair colliding over several steps counts once)


class WarningLineCounter:
    """Counts the lines of a growing log that match ``pattern``, from the pieces read off its end.

    A read may end inside a line (SUMO writes its log in buffered blocks): that line is kept and
    counted once complete, so a warning split across two reads is neither lost nor counted twice."""

    def __init__(self, pattern: re.Pattern[str]) -> None:
        self.pattern = pattern
        self._partial = ""

    def feed(self, text: str) -> int:
        """The matching lines completed by ``text``."""
        complete, _, self._partial = (self._partial + text).rpartition("\n")
        return sum(1 for line in complete.split("\n") if self.pattern.search(line))

    def finish(self, text: str = "") -> int:
        """The matching lines in ``text`` and in the last line, complete or not (the log has ended)."""
        n = self.feed(text)
        rest, self._partial = self._partial, ""
        return n + int(bool(self.pattern.search(rest)))


@dataclass(frozen=True)
class StepResult:
    snapshot: StateSnapshot
    departed_ids: tuple[str, ...]
    arrived_ids: tuple[str, ...]
    sumo_warnings: SumoWarnings = field(default_factory=SumoWarnings)
    pending: int = 0   # vehicles whose depart time has passed but could not be inserted yet
    pending_ids: tuple[str, ...] = ()


@dataclass(frozen=True)
class CommandOutcome:
    vehicle_id: str
    accepted: bool
    reason: str = ""
    detail: str = ""


def sumo_options(files: ScenarioFiles, tripinfo_file: Path, log_file: Path) -> list[str]:
    spec = files.spec
    opts = [
        "sumo", "-n", str(files.net_file), "-r", str(files.route_file),
        "--step-length", f"{spec.step_length_s:g}", "--begin", "0",
        "--time-to-teleport", "-1", "--default.speeddev", "0",
        # SUMO registers a "collision" whenever a gap falls below the follower's minGap (2.5 m for
        # the cav vType), which the planner's 1.6 m clearance does by design; factor 0 makes SUMO
        # count only physical contact (bumpers meeting, shapes overlapping inside the junction), an
        # independent check beside the project's own 1.5 m gap metric. Detection only: with
        # action "warn" nothing about the motion changes.
        "--collision.action", "warn", "--collision.check-junctions", "true",
        "--collision.mingap-factor", "0",
        "--tripinfo-output", str(tripinfo_file), "--tripinfo-output.write-unfinished", "true",
        "--no-step-log", "true", "--duration-log.disable", "true",
        "--seed", str(spec.seed), "--error-log", str(log_file), "--verbose", "false",
    ]
    if files.additional_files:
        opts += ["-a", ",".join(str(p) for p in files.additional_files)]
    return opts


class SumoSession:
    """One libsumo simulation: ``start()``, ``step()``, ``apply_command()``, ``close()`` (idempotent).

    SUMO's outputs (tripinfo, message log) go to ``output_dir``; without one, to a temporary
    directory that ``close()`` removes."""

    def __init__(self, files: ScenarioFiles, *, sumo: ModuleType | None = None,
                 extra_args: tuple[str, ...] | list[str] = (), output_dir: Path | None = None,
                 signal_controller: SignalController | None = None) -> None:
        """``signal_controller``: the runtime signal controller to step (a learning environment
        passes its own); by default the scenario's (``sim_bridge.signals.driver``)."""
        self.files = files
        self.signal_controller = signal_controller
        self._sumo = sumo
        self._extra_args = tuple(extra_args)
        self._output_dir = output_dir
        self._own_tmp: Path | None = None
        self._started = False
        self._closed = False
        self._map: IntersectionMap | None = None
        self._limits: ValidationLimits | None = None
        self._step_index = 0
        self._static: dict[str, tuple[tuple[str, ...], float, float]] = {}
        self._positions: dict[str, tuple[float, float]] = {}
        self._prev_positions: dict[str, tuple[float, float]] = {}
        self._arrived: set[str] = set()
        self._managed: set[str] = set()
        self._commanded: set[str] = set()   # vehicles with a command applied for the next step
        self._colliding: set[tuple[str, str]] = set()
        self._pending_ids: tuple[str, ...] = ()
        self._log_handle = None
        self._log_counter = WarningLineCounter(_EMERGENCY_RE)
        self.rejections = RejectionCounter()
        self.accepted_commands = 0
        self.total_warnings = SumoWarnings()
        # SUMO writes its message log in buffered blocks: what a step reads lags the simulation,
        # and the last block only reaches the file when SUMO closes. close() reads it here (also
        # added to total_warnings); whoever sums the steps' warnings adds these once SUMO is closed
        self.warnings_at_close = SumoWarnings()
        self.tripinfo_file: Path | None = None
        self.log_file: Path | None = None

    # --- lifecycle ----------------------------------------------------------------------------
    def start(self) -> SumoSession:
        global _ACTIVE_SESSION
        if self._closed:
            raise SessionError("this SumoSession was closed; create a new one")
        if self._started:
            return self
        if _ACTIVE_SESSION is not None:
            raise SessionError(
                "another SumoSession is running in this process (libsumo allows one); close it first"
            )
        if self._sumo is None:
            try:
                import libsumo
            except ImportError as exc:
                raise SessionError("libsumo is not installed: pip install libsumo") from exc
            self._sumo = libsumo
        if self._output_dir is None:
            self._own_tmp = Path(tempfile.mkdtemp(prefix="dsip-sumo-"))
            out = self._own_tmp
        else:
            out = Path(self._output_dir)
            out.mkdir(parents=True, exist_ok=True)
        self.tripinfo_file = out / "tripinfo.xml"
        self.log_file = out / "sumo-messages.log"
        self.log_file.write_text("")
        self._map = self.intersection_map()
        if self.signal_controller is None and self.files.spec.controller in RUNTIME_SIGNALS:
            from sim_bridge.signals.driver import signal_controller_for

            self.signal_controller = signal_controller_for(self.files)
        self._limits = ValidationLimits(bounds_m=self._map.bounds_m,
                                        speed_limit_mps=self.files.spec.speed_limit_mps,
                                        step_length_s=self.files.spec.step_length_s)
        cmd = sumo_options(self.files, self.tripinfo_file, self.log_file) + list(self._extra_args)
        try:
            self._sumo.start(cmd)
        except Exception as exc:  # libsumo raises its own TraCIException / FatalTraCIError
            if self._own_tmp is not None:
                shutil.rmtree(self._own_tmp, ignore_errors=True)
                self._own_tmp = None
            raise SessionError(f"SUMO failed to start ({' '.join(cmd)}): {exc}") from exc
        _ACTIVE_SESSION = self
        self._started = True
        self._log_handle = self.log_file.open("r", encoding="utf-8", errors="replace")
        if self.signal_controller is not None:
            self.set_signal_state(self.signal_controller.initial_state())
        return self

    def _observe_movements(self, phase: int) -> MovementObservation:
        from sim_bridge.signals.driver import read_observation

        return read_observation(self._sumo, self.files.spec.lanes_per_direction, phase, self.time_s)

    def set_signal_state(self, state: str) -> None:
        """Show ``state`` (one character per signal link) from the next step on."""
        sumo = self._require_running()
        try:
            sumo.trafficlight.setRedYellowGreenState(JUNCTION_ID, state)
        except Exception as exc:
            raise SessionError(f"SUMO refused the signal state {state!r}: {exc}") from exc

    def close(self) -> None:
        global _ACTIVE_SESSION
        if self._closed:
            return
        self._closed = True
        if self._started:
            try:
                self._sumo.close()
            except Exception as exc:  # closing must not raise from a finally block
                log.warning("libsumo close failed: %s", exc)
            if _ACTIVE_SESSION is self:
                _ACTIVE_SESSION = None
        if self._log_handle is not None:
            try:
                late = self._log_counter.finish(self._log_handle.read())
            except OSError as exc:   # closing must not raise; the count is then short, and says so
                log.warning("could not read the end of SUMO's message log %s: %s", self.log_file, exc)
                late = self._log_counter.finish("")
            self._log_handle.close()
            self._log_handle = None
            self.warnings_at_close = SumoWarnings(emergency_braking=late)
            self.total_warnings = replace(
                self.total_warnings, emergency_braking=self.total_warnings.emergency_braking + late)
        if self._own_tmp is not None:   # nobody asked for the files: every run left one behind
            shutil.rmtree(self._own_tmp, ignore_errors=True)
            self._own_tmp = None

    def __enter__(self) -> SumoSession:
        return self.start()

    def __exit__(self, *exc_info) -> None:
        self.close()

    def _require_running(self) -> ModuleType:
        if not self._started or self._closed:
            raise SessionError("SumoSession is not running: call start() first (and not after close())")
        return self._sumo

    # --- properties ---------------------------------------------------------------------------
    @property
    def step_index(self) -> int:
        return self._step_index

    @property
    def next_step_index(self) -> int:
        return self._step_index + 1

    @property
    def step_length_s(self) -> float:
        return self.files.spec.step_length_s

    @property
    def time_s(self) -> float:
        return round(self._step_index * self.step_length_s, 9)

    def intersection_map(self) -> IntersectionMap:
        if self._map is None:
            spec = self.files.spec
            self._map = load_intersection_map(self.files.net_file,
                                              network_id=f"layout{spec.layout}-{spec.cache_key()}")
        return self._map

    def pending_departures(self) -> tuple[str, ...]:
        """Vehicles whose depart time has passed but that SUMO could not insert yet (after the last step)."""
        self._require_running()
        return self._pending_ids

    def active_ids(self) -> tuple[str, ...]:
        return tuple(self._positions)

    # --- stepping -----------------------------------------------------------------------------
    def step(self) -> StepResult:
        sumo = self._require_running()
        tc = sumo.constants
        try:
            sumo.simulationStep()
            departed = tuple(sumo.simulation.getDepartedIDList())
            arrived = tuple(sumo.simulation.getArrivedIDList())
            colliding = {(c.collider, c.victim) for c in sumo.simulation.getCollisions()}
            var_ids = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_ACCELERATION,
                       tc.VAR_LANE_ID, tc.VAR_ROUTE_INDEX)
            for vid in departed:
                sumo.vehicle.subscribe(vid, var_ids)
                self._static[vid] = (tuple(sumo.vehicle.getRoute(vid)), float(sumo.vehicle.getLength(vid)),
                                     float(sumo.vehicle.getWidth(vid)))
            results = sumo.vehicle.getAllSubscriptionResults()
            ids = sumo.vehicle.getIDList()
            pending_ids = tuple(sumo.simulation.getPendingVehicles())
        except Exception as exc:
            raise SessionError(f"SUMO step {self._step_index + 1} failed: {exc}") from exc
        self._step_index += 1
        self._commanded = set()
        for vid in arrived:
            self._static.pop(vid, None)
            self._managed.discard(vid)
            self._arrived.add(vid)

        vehicles = []
        positions: dict[str, tuple[float, float]] = {}
        for vid in ids:
            r = results.get(vid)
            if r is None:
                continue
            x, y = r[tc.VAR_POSITION]
            route, length, width = self._static[vid]
            vehicles.append(VehicleState(
                id=vid, x_m=float(x), y_m=float(y), heading_rad=sumo_deg_to_heading_rad(r[tc.VAR_ANGLE]),
                speed_mps=float(r[tc.VAR_SPEED]), accel_mps2=float(r[tc.VAR_ACCELERATION]),
                lane_id=r[tc.VAR_LANE_ID], route_edges=route, route_index=int(r[tc.VAR_ROUTE_INDEX]),
                length_m=length, width_m=width,
            ))
            positions[vid] = (float(x), float(y))
        self._prev_positions = self._positions
        self._positions = positions
        self._pending_ids = pending_ids
        emergency = self._count_new_warnings()
        # with --collision.action warn a collision persists over steps: count each pair once per episode
        new_collisions = len(colliding - self._colliding)
        self._colliding = colliding
        warnings = SumoWarnings(emergency_braking=emergency, collisions=new_collisions)
        self.total_warnings = SumoWarnings(
            emergency_braking=self.total_warnings.emergency_braking + warnings.emergency_braking,
            collisions=self.total_warnings.collisions + warnings.collisions,
        )
        snapshot = StateSnapshot(step=self._step_index, time_s=self.time_s, step_length_s=self.step_length_s,
                                 vehicles=tuple(vehicles))
        if self.signal_controller is not None:
            state = self.signal_controller.step(self.step_length_s, self._observe_movements)
            if state is not None:
                self.set_signal_state(state)
        return StepResult(snapshot=snapshot, departed_ids=departed, arrived_ids=arrived,
                          sumo_warnings=warnings, pending=len(pending_ids), pending_ids=pending_ids)

    def _executed_speed_mps(self, vid: str) -> float | None:
        """Displacement over the last step / dt (None when the vehicle was not there a step ago)."""
        now, before = self._positions.get(vid), self._prev_positions.get(vid)
        if now is None or before is None:
            return None
        return math.hypot(now[0] - before[0], now[1] - before[1]) / self.step_length_s

    def _count_new_warnings(self) -> int:
        if self._log_handle is None:
            return 0
        return self._log_counter.feed(self._log_handle.read())

    # --- commands -----------------------------------------------------------------------------
    def validate(self, cmd: VehicleCommand) -> Verdict:
        self._require_running()
        return validate_command(cmd, expected_step=self.next_step_index, positions_m=self._positions,
                                departed_ids=self._arrived, limits=self._limits,
                                commanded_ids=self._commanded)

    def apply_command(self, cmd: VehicleCommand) -> CommandOutcome:
        sumo = self._require_running()
        verdict = self.validate(cmd)
        if not verdict.accepted:
            self.rejections.add(verdict.reason)
            log.warning("rejected command for vehicle %r at step %d: %s (%s)", cmd.vehicle_id,
                        self.next_step_index, verdict.reason, verdict.detail)
            return CommandOutcome(cmd.vehicle_id, False, verdict.reason, verdict.detail)
        vid = cmd.vehicle_id
        try:
            if cmd.mode == MODE_SUMO:
                if vid in self._managed:
                    sumo.vehicle.setLaneChangeMode(vid, DEFAULT_LANE_CHANGE_MODE)
                    sumo.vehicle.setSpeed(vid, -1)
                    # a released vehicle is still a connected automated vehicle: SUMO's car-following
                    # keeps the short headway it was planned with (with the vType's tau = 1 s and
                    # minGap = 2.5 m, Krauss emergency-braked platoons leaving the junction at
                    # 13 m/s with 2-3 m gaps on release; with tau = 0.3 s it still braked
                    # 4.5-5.4 m/s^2 behind a leader at the same 13 m/s 1.6-4 m ahead, with 0.1 s
                    # 0-4.2 m/s^2: planner_node.intake.handover)
                    sumo.vehicle.setTau(vid, RELEASED_TAU_S)
                    sumo.vehicle.setMinGap(vid, RELEASED_MIN_GAP_M)
                    # SUMO's own speed of a vehicle placed by moveToXY lags the placements (it never
                    # falls faster than 9 m/s^2): hand over at the speed it was really moving, so its
                    # car-following does not start from a speed the vehicle never had
                    executed = self._executed_speed_mps(vid)
                    if executed is not None:
                        sumo.vehicle.setPreviousSpeed(vid, executed)
                    self._managed.discard(vid)
            else:
                if vid not in self._managed:
                    sumo.vehicle.setLaneChangeMode(vid, MANAGED_LANE_CHANGE_MODE)
                    self._managed.add(vid)
                angle = (heading_rad_to_sumo_deg(cmd.heading_rad) if math.isfinite(cmd.heading_rad)
                         else sumo.constants.INVALID_DOUBLE_VALUE)
                sumo.vehicle.moveToXY(vid, "", -1, cmd.x_m, cmd.y_m, angle, KEEP_ROUTE_EXACT,
                                      MATCH_THRESHOLD_M)
        except Exception as exc:  # a TraCIException for this vehicle must not end the run
            self.rejections.add(REASON_SUMO_REFUSED)
            log.warning("SUMO refused the command for vehicle %r at step %d: %s", vid,
                        self.next_step_index, exc)
            return CommandOutcome(vid, False, REASON_SUMO_REFUSED, str(exc))
        self.accepted_commands += 1
        self._commanded.add(vid)
        return CommandOutcome(vid, True)

    # --- summary ------------------------------------------------------------------------------
    def metrics_summary(self) -> dict[str, object]:
        """Session-level counters (the traffic metrics live in ``sim_bridge.metrics``)."""
        return {
            "step_index": self._step_index,
            "time_s": self.time_s,
            "accepted_commands": self.accepted_commands,
            "rejected_commands": self.rejections.total,
            "rejections_by_reason": self.rejections.as_dict(),
            "sumo_emergency_braking_warnings": self.total_warnings.emergency_braking,
            "sumo_collision_warnings": self.total_warnings.collisions,
            "managed_vehicles": len(self._managed),
        }
