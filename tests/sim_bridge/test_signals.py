"""Runtime signal control (sim_bridge.signals.core) and the actuated program: pure, no ROS."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

from sim_bridge.scenario import SignalPlan
from sim_bridge.signals.core import (
    ALL_RED,
    AMBER,
    GREEN,
    MOVEMENT_INDEX,
    N_MOVEMENTS,
    PHASE_MOVEMENTS,
    MovementObservation,
    PhaseSequencer,
    SignalControlError,
    SignalController,
    SignalTiming,
    intersection_pressure,
    max_pressure_phase,
    movement_observation,
    phase_pressure,
    queue_length,
)

# the 4-lane junction's signal links: (index, approach, movement) for straight and left of every arm
LINKS = [(i, arm, m) for i, (arm, m) in enumerate((a, m) for a in "NESW" for m in "SL")]


def obs_with(vehicles_in: dict[tuple[str, str], int], vehicles_out: dict[tuple[str, str], int] | None = None,
             phase: int = 0) -> MovementObservation:
    vin = [0] * N_MOVEMENTS
    vout = [0] * N_MOVEMENTS
    for key, n in vehicles_in.items():
        vin[MOVEMENT_INDEX[key]] = n
    for key, n in (vehicles_out or {}).items():
        vout[MOVEMENT_INDEX[key]] = n
    return MovementObservation(time_s=0.0, phase=phase, vehicles_in=tuple(vin), halting_in=tuple(vin),
                               vehicles_out=tuple(vout), lanes_in=(1,) * 12, lanes_out=(1,) * 12)


def test_max_pressure_picks_the_phase_with_the_largest_pressure():
    # EW left: 6 + 5 in, 1 out = 10; NS straight 8 + 8 in but 5 + 5 downstream = 6; others smaller
    obs = obs_with({("N", "S"): 8, ("S", "S"): 8, ("E", "L"): 6, ("W", "L"): 5, ("N", "L"): 2},
                   {("N", "S"): 5, ("S", "S"): 5, ("E", "L"): 1})
    assert [phase_pressure(obs, p) for p in range(4)] == [6.0, 2.0, 0.0, 10.0]
    assert max_pressure_phase(obs) == 3
    # downstream queues count: the same upstream with the exits of EW left blocked loses to NS straight
    blocked = obs_with({("N", "S"): 8, ("S", "S"): 8, ("E", "L"): 6, ("W", "L"): 5},
                       {("E", "L"): 6, ("W", "L"): 5})
    assert max_pressure_phase(blocked) == 0


def test_max_pressure_keeps_the_current_phase_on_a_tie():
    obs = obs_with({("N", "S"): 4, ("E", "S"): 4}, phase=2)
    assert max_pressure_phase(obs) == 2
    assert max_pressure_phase(obs_with({("N", "S"): 4, ("E", "S"): 4}, phase=1)) == 0


def test_right_turns_are_in_no_phase_and_add_no_pressure():
    rights = {MOVEMENT_INDEX[(arm, "R")] for arm in "NESW"}
    assert not rights & {i for p in PHASE_MOVEMENTS for i in p}
    obs = obs_with({("N", "R"): 9, ("S", "S"): 2})
    assert intersection_pressure(obs) == 2.0 and queue_length(obs) == 11


def test_movement_observation_counts_by_route_and_speed():
    approaching = [("N", "S", 0.0), ("N", "S", 5.0), ("N", "E", 0.05), ("W", "N", 3.0)]
    obs = movement_observation(12.0, 1, 2, approaching, {"S": 4, "E": 1})
    assert obs.vehicles_in[MOVEMENT_INDEX[("N", "S")]] == 2
    assert obs.halting_in[MOVEMENT_INDEX[("N", "S")]] == 1
    assert obs.halting_in[MOVEMENT_INDEX[("N", "L")]] == 1       # N -> E is the north arm's left
    assert obs.vehicles_in[MOVEMENT_INDEX[("W", "L")]] == 1       # W -> N is the west arm's left
    assert obs.vehicles_out[MOVEMENT_INDEX[("N", "S")]] == 4      # it leaves by S_out
    assert obs.vehicles_out[MOVEMENT_INDEX[("W", "S")]] == 1      # W -> E leaves by E_out
    # 2 lanes per direction: straight and right share lane 0, left has lane 1
    assert obs.lanes_in == (1,) * 12


def step_until(seq: PhaseSequencer, seconds: float, dt: float = 0.1) -> None:
    for _ in range(round(seconds / dt)):
        seq.advance(dt)


def test_sequencer_holds_the_minimum_green_then_amber_and_all_red():
    seq = PhaseSequencer(SignalTiming(min_green_s=10.0, decision_interval_s=5.0, amber_s=3.0, all_red_s=2.0))
    assert seq.signal_state(LINKS) == "GrrrGrrr"         # NS straight: N and S straight links
    step_until(seq, 9.9)
    assert not seq.decision_due()
    step_until(seq, 0.1)
    assert seq.decision_due()
    seq.choose(0)                                         # keep: next decision 5 s later
    step_until(seq, 4.9)
    assert not seq.decision_due()
    step_until(seq, 0.1)
    assert seq.decision_due()
    seq.choose(3)                                         # EW left: amber of NS straight first
    assert (seq.stage, seq.signal_state(LINKS)) == (AMBER, "yrrryrrr")
    step_until(seq, 3.0)
    assert (seq.stage, seq.signal_state(LINKS)) == (ALL_RED, "rrrrrrrr")
    step_until(seq, 2.0)
    assert (seq.stage, seq.signal_state(LINKS)) == (GREEN, "rrrGrrrG")
    assert not seq.decision_due() and seq.switches == 1


def test_controller_asks_the_policy_only_when_due_and_reports_changes():
    asked = []

    def policy(obs: MovementObservation) -> int:
        asked.append(obs.time_s)
        return 2

    timing = SignalTiming(min_green_s=10.0, decision_interval_s=5.0)
    ctrl = SignalController(policy, timing, LINKS, 2)
    assert ctrl.initial_state() == "GrrrGrrr"
    shown = []
    for k in range(1, 260):
        state = ctrl.step(0.1, lambda phase: obs_with({}, phase=phase))
        if state is not None:
            shown.append((round(k * 0.1, 1), state))
    assert len(asked) == 2          # at 10 s (switch) and 10 s into EW straight's green (25 s: keep)
    assert shown == [(10.0, "yrrryrrr"), (13.0, "rrrrrrrr"), (15.0, "rrGrrrGr")]


def test_controller_without_policy_waits_for_decide():
    ctrl = SignalController(None, SignalTiming(min_green_s=1.0, decision_interval_s=1.0), LINKS, 2)
    ctrl.initial_state()
    for _ in range(10):
        ctrl.step(0.1, lambda phase: obs_with({}, phase=phase))
    assert ctrl.awaiting is not None
    ctrl.step(0.1, lambda phase: pytest.fail("asked again while a decision is awaited"))
    assert ctrl.decide(1) == "yrrryrrr"
    with pytest.raises(SignalControlError, match="no decision"):
        ctrl.decide(1)


def test_bad_phase_and_bad_timing_are_refused():
    seq = PhaseSequencer(SignalTiming())
    with pytest.raises(SignalControlError, match="phase 4"):
        seq.choose(4)
    with pytest.raises(ValueError, match="min_green_s"):
        SignalTiming(min_green_s=0)
    with pytest.raises(ValueError, match="amber_s"):
        SignalTiming(amber_s=-1)


# --- SUMO's actuated program -------------------------------------------------------------------

def test_actuated_program_has_min_max_green_gap_and_fixed_clearance(make_scenario):
    files = make_scenario(controller="actuated", duration_s=60.0)
    (tls,) = files.additional_files
    logic = ET.parse(tls).getroot().find("tlLogic")
    assert logic.get("type") == "actuated"
    params = {p.get("key"): float(p.get("value")) for p in logic.iter("param")}
    plan = SignalPlan()
    assert params == {"max-gap": plan.max_gap_s, "detector-gap": plan.detector_gap_s,
                      "passing-time": plan.passing_time_s}
    phases = list(logic.iter("phase"))
    greens = [p for p in phases if "G" in p.get("state")]
    assert len(greens) == 4 and len(phases) == 12
    for p in greens:
        assert (float(p.get("minDur")), float(p.get("maxDur"))) == (6.0, 50.0)
    for p in phases:
        if "G" not in p.get("state"):     # amber and all-red are not actuated
            assert p.get("minDur") is None and float(p.get("duration")) in (3.0, 2.0)


def test_actuated_signal_gets_detectors_and_extends_green_while_gaps_are_short(make_scenario):
    import libsumo

    from sim_bridge.session import SumoSession

    files = make_scenario(controller="actuated", density="MaxD", duration_s=100.0)
    with SumoSession(files) as session:
        greens = []
        state, since = None, 0.0
        for _ in range(1000):
            session.step()
            now = libsumo.trafficlight.getRedYellowGreenState("C")
            if now != state:
                if state is not None and "G" in state:
                    greens.append(round(session.time_s - since, 1))
                state, since = now, session.time_s
        loops = libsumo.inductionloop.getIDList()
    # one detector per approach lane a green serves (2 lanes x 4 arms)
    assert len(loops) == 8
    # the first greens end at their 6 s minimum (no vehicle has reached the detectors yet); once
    # the saturated approaches keep the gaps short, greens run on past it, up to the 50 s maximum
    assert greens[0] == pytest.approx(6.0)
    assert max(greens) > 6.0 + 5.0 and max(greens) <= 50.0 + 0.1
