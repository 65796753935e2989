"""Pure signal control: movements, Table II's phases, the phase sequencer and max-pressure.

The twelve movements are (approach arm, L/S/R) in the order of ``MOVEMENT_KEYS``. Table II's four
green phases serve NS straight, NS left, EW straight and EW left; right turns are uncontrolled
(always green) and belong to no phase. A switch between greens shows amber then all-red
(``SignalTiming``). Nothing here talks to SUMO: observations are built from counts read off the
simulation (``sim_bridge.signals.driver.read_observation``), only when a decision is due.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass

from sim_bridge.scenario import ARMS, GREEN_PHASES, MOVEMENTS, movement_lanes, movement_target

MOVEMENT_KEYS: tuple[tuple[str, str], ...] = tuple((arm, m) for arm in ARMS for m in MOVEMENTS)
MOVEMENT_INDEX = {key: i for i, key in enumerate(MOVEMENT_KEYS)}
N_MOVEMENTS = len(MOVEMENT_KEYS)
N_PHASES = len(GREEN_PHASES)
# the movements each green phase serves, as indices into MOVEMENT_KEYS
PHASE_MOVEMENTS: tuple[tuple[int, ...], ...] = tuple(
    tuple(MOVEMENT_INDEX[(arm, movement)] for arm in arms) for arms, movement in GREEN_PHASES)
PHASE_NAMES = tuple(f"{''.join(arms)}_{'straight' if m == 'S' else 'left'}" for arms, m in GREEN_PHASES)
HALTING_SPEED_MPS = 0.1      # SUMO's halting threshold (getLastStepHaltingNumber)
# (movement index -> exit arm): the edge a movement's vehicles leave by
_EXIT_ARM = tuple(movement_target(arm, m) for arm, m in MOVEMENT_KEYS)


class SignalControlError(ValueError):
    """A signal controller that cannot run as configured (bad phase, bad links)."""


@dataclass(frozen=True)
class SignalTiming:
    """When a runtime signal controller decides, and the clearance of every switch."""

    min_green_s: float = 10.0          # a green lasts at least this long
    decision_interval_s: float = 5.0   # past the minimum, the controller is asked again this often
    amber_s: float = 3.0
    all_red_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("min_green_s", "decision_interval_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"signal timing {name} must be a positive number of seconds, got {value!r}")
        for name in ("amber_s", "all_red_s"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"signal timing {name} must be >= 0 s, got {value!r}")


@dataclass(frozen=True)
class MovementObservation:
    """Per-movement counts at one instant (12 entries each, ``MOVEMENT_KEYS`` order).

    ``vehicles_in``: vehicles of the movement on its approach edge (Varaiya's point queue: every
    vehicle in the link waiting to use the movement); ``halting_in``: those slower than 0.1 m/s;
    ``vehicles_out``: vehicles on the edge the movement leaves by (shared by the movements into
    that exit); ``lanes_in``/``lanes_out``: the movement's approach and exit lanes."""

    time_s: float
    phase: int                          # the green phase shown or being switched to
    vehicles_in: tuple[int, ...]
    halting_in: tuple[int, ...]
    vehicles_out: tuple[int, ...]
    lanes_in: tuple[int, ...]
    lanes_out: tuple[int, ...]

    def __post_init__(self) -> None:
        for name in ("vehicles_in", "halting_in", "vehicles_out", "lanes_in", "lanes_out"):
            if len(getattr(self, name)) != N_MOVEMENTS:
                raise ValueError(f"{name} must have {N_MOVEMENTS} entries, got {len(getattr(self, name))}")
        if not 0 <= self.phase < N_PHASES:
            raise ValueError(f"phase must be 0..{N_PHASES - 1}, got {self.phase}")

    def movement_pressure(self, i: int) -> float:
        """Upstream minus downstream vehicles of movement ``i``."""
        return float(self.vehicles_in[i] - self.vehicles_out[i])


def movement_lane_counts(lanes_per_direction: int) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """(approach lanes, exit lanes) of each movement, ``MOVEMENT_KEYS`` order."""
    lanes = [movement_lanes(lanes_per_direction, m) for _, m in MOVEMENT_KEYS]
    return (tuple(len({a for a, _ in pairs}) for pairs in lanes),
            tuple(len({b for _, b in pairs}) for pairs in lanes))


def movement_observation(time_s: float, phase: int, lanes_per_direction: int,
                         approaching: Iterable[tuple[str, str, float]],
                         exit_vehicles: Mapping[str, int]) -> MovementObservation:
    """The counts of one instant from what was read off the simulation: ``approaching`` holds
    (approach arm, exit arm, speed m/s) of every vehicle on an approach edge, ``exit_vehicles``
    the vehicles on each exit edge (by arm)."""
    vin = [0] * N_MOVEMENTS
    halt = [0] * N_MOVEMENTS
    for approach, target, speed_mps in approaching:
        for m in MOVEMENTS:
            if movement_target(approach, m) == target:
                i = MOVEMENT_INDEX[(approach, m)]
                vin[i] += 1
                halt[i] += int(speed_mps < HALTING_SPEED_MPS)
                break
    lanes_in, lanes_out = movement_lane_counts(lanes_per_direction)
    return MovementObservation(time_s=time_s, phase=phase, vehicles_in=tuple(vin), halting_in=tuple(halt),
                               vehicles_out=tuple(int(exit_vehicles.get(a, 0)) for a in _EXIT_ARM),
                               lanes_in=lanes_in, lanes_out=lanes_out)


def phase_pressure(obs: MovementObservation, phase: int) -> float:
    """Varaiya's pressure of a phase: the sum over its movements of upstream minus downstream."""
    return sum(obs.movement_pressure(i) for i in PHASE_MOVEMENTS[phase])


def intersection_pressure(obs: MovementObservation) -> float:
    """MPLight's pressure of the intersection: |sum over signalled movements of in - out|."""
    return abs(sum(obs.movement_pressure(i) for p in PHASE_MOVEMENTS for i in p))


def queue_length(obs: MovementObservation) -> int:
    """Halting vehicles on every approach (CoLight's reward, negated)."""
    return sum(obs.halting_in)


def max_pressure_phase(obs: MovementObservation) -> int:
    """The phase of the largest pressure; a tie keeps the current phase, else the lowest index."""
    pressures = [phase_pressure(obs, p) for p in range(N_PHASES)]
    best = max(pressures)
    if pressures[obs.phase] == best:
        return obs.phase
    return pressures.index(best)


Policy = Callable[[MovementObservation], int]

GREEN, AMBER, ALL_RED = "green", "amber", "all_red"


class PhaseSequencer:
    """Table II's phases with amber and all-red between two different greens.

    ``advance(dt)`` moves time on; ``decision_due()`` says when the policy is asked (in green,
    once the minimum green is over, then every decision interval); ``choose(phase)`` keeps the
    green or starts the switch to another. ``signal_state(links)`` is the SUMO state string."""

    def __init__(self, timing: SignalTiming, first_phase: int = 0) -> None:
        if not 0 <= first_phase < N_PHASES:
            raise SignalControlError(f"first_phase must be 0..{N_PHASES - 1}, got {first_phase}")
        self.timing = timing
        self.phase = first_phase      # the green shown, or the one being switched to
        self._previous = first_phase  # the green the amber belongs to
        self.stage = GREEN
        self.stage_elapsed_s = 0.0
        self._since_decision_s = 0.0
        self._decided = False         # a decision was made in this green
        self.switches = 0

    def advance(self, dt_s: float) -> None:
        self.stage_elapsed_s += dt_s
        self._since_decision_s += dt_s
        t, eps = self.timing, 1e-9
        if self.stage == AMBER and self.stage_elapsed_s >= t.amber_s - eps:
            self.stage, self.stage_elapsed_s = ALL_RED, self.stage_elapsed_s - t.amber_s
        if self.stage == ALL_RED and self.stage_elapsed_s >= t.all_red_s - eps:
            self.stage, self.stage_elapsed_s = GREEN, self.stage_elapsed_s - t.all_red_s
            self._decided = False

    def time_to_event_s(self) -> float:
        """Simulated time until the stage ends or the next decision is due (0: due now)."""
        t = self.timing
        if self.stage == AMBER:
            left = t.amber_s - self.stage_elapsed_s
        elif self.stage == ALL_RED:
            left = t.all_red_s - self.stage_elapsed_s
        elif not self._decided:
            left = t.min_green_s - self.stage_elapsed_s
        else:
            left = t.decision_interval_s - self._since_decision_s
        return max(0.0, left)

    def decision_due(self) -> bool:
        t, eps = self.timing, 1e-9
        if self.stage != GREEN or self.stage_elapsed_s < t.min_green_s - eps:
            return False
        return not self._decided or self._since_decision_s >= t.decision_interval_s - eps

    def choose(self, phase: int) -> None:
        if not (isinstance(phase, int) and 0 <= phase < N_PHASES):
            raise SignalControlError(f"a policy chose phase {phase!r}; the phases are 0..{N_PHASES - 1}")
        self._since_decision_s = 0.0
        self._decided = True
        if phase == self.phase:
            return
        self._previous, self.phase = self.phase, phase
        self.switches += 1
        self.stage, self.stage_elapsed_s = AMBER, 0.0
        self.advance(0.0)      # zero amber or all-red: straight on

    def signal_state(self, links: Sequence[tuple[int, str, str]]) -> str:
        """One character per link index: G for the movements of the green, y for those of the
        green that is ending (amber), r otherwise."""
        size = max(i for i, _, _ in links) + 1
        chars = ["r"] * size
        if self.stage == ALL_RED:
            return "".join(chars)
        served = self.phase if self.stage == GREEN else self._previous
        ch = "G" if self.stage == GREEN else "y"
        movements = {MOVEMENT_KEYS[i] for i in PHASE_MOVEMENTS[served]}
        for index, arm, movement in links:
            if (arm, movement) in movements:
                chars[index] = ch
        return "".join(chars)


class SignalController:
    """A policy behind a sequencer.

    ``step(dt_s, observe_now)`` advances the sequencer and, when a decision is due, calls
    ``observe_now(phase)`` and asks the policy; it returns the signal state when it changed
    (None otherwise). Without a policy (a learning environment drives it) a due decision is left
    in ``awaiting`` until ``decide(phase)``; the green goes on meanwhile."""

    def __init__(self, policy: Policy | None, timing: SignalTiming, links: Sequence[tuple[int, str, str]],
                 lanes_per_direction: int) -> None:
        if not links:
            raise SignalControlError("the junction has no signal-controlled links")
        self.policy = policy
        self.sequencer = PhaseSequencer(timing)
        self.links = tuple(links)
        self.lanes_per_direction = lanes_per_direction
        self.decisions = 0
        self.awaiting: MovementObservation | None = None
        self._shown: str | None = None

    def state(self) -> str:
        return self.sequencer.signal_state(self.links)

    def initial_state(self) -> str:
        """The state to show before the first step."""
        self._shown = self.state()
        return self._shown

    def _changed(self) -> str | None:
        state = self.state()
        if state == self._shown:
            return None
        self._shown = state
        return state

    def step(self, dt_s: float, observe_now: Callable[[int], MovementObservation]) -> str | None:
        seq = self.sequencer
        seq.advance(dt_s)
        if self.awaiting is None and seq.decision_due():
            obs = observe_now(seq.phase)
            if self.policy is None:
                self.awaiting = obs
            else:
                self.decisions += 1
                seq.choose(self.policy(obs))
        return self._changed()

    def decide(self, phase: int) -> str | None:
        """The answer to ``awaiting`` (environment-driven controllers); the new signal state when
        it changed (None otherwise), to show from the next step on."""
        if self.awaiting is None:
            raise SignalControlError("no decision is awaited")
        self.awaiting = None
        self.decisions += 1
        self.sequencer.choose(phase)
        return self._changed()
