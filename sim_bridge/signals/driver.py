"""The runtime signal controller of a scenario: its junction's signal links and its policy.

``max-pressure`` needs no data; the learned controllers load their shipped checkpoint for the
scenario's layout (``sim_bridge.signals.learned.checkpoint``), which is refused, naming the file
and the command that rebuilds it, when missing, corrupt or trained for another layout.
"""

from __future__ import annotations

from types import ModuleType

from sim_bridge.errors import SessionError
from sim_bridge.scenario import ARMS, RUNTIME_SIGNALS, ScenarioFiles, controlled_links
from sim_bridge.signals.core import (
    MovementObservation,
    SignalControlError,
    SignalController,
    SignalTiming,
    max_pressure_phase,
    movement_observation,
)

# max-pressure: Varaiya (2013) decides once per fixed slot; here a green lasts at least 10 s
# and is reconsidered every 5 s after that (LibSignal's and RESCO's max-pressure agents use a
# 10 s minimum too), with Table II's clearance on every switch
MAX_PRESSURE_TIMING = SignalTiming(min_green_s=10.0, decision_interval_s=5.0)


def signal_controller_for(files: ScenarioFiles) -> SignalController:
    """The controller ``files.spec.controller`` names, bound to the scenario's signal links (a
    learned one with its shipped checkpoint for the scenario's layout)."""
    spec = files.spec
    name = spec.controller
    if name not in RUNTIME_SIGNALS:
        raise SignalControlError(f"{name} is not a runtime signal controller ({', '.join(RUNTIME_SIGNALS)})")
    links = controlled_links(files.net_file)
    plan = spec.signal_plan
    if name == "max-pressure":
        timing = SignalTiming(MAX_PRESSURE_TIMING.min_green_s, MAX_PRESSURE_TIMING.decision_interval_s,
                              plan.amber_s, plan.all_red_s)
        return SignalController(max_pressure_phase, timing, links, spec.lanes_per_direction)
    from sim_bridge.signals.learned.checkpoint import load_policy

    policy, timing = load_policy(name, spec.layout)
    timing = SignalTiming(timing.min_green_s, timing.decision_interval_s, plan.amber_s, plan.all_red_s)
    return SignalController(policy, timing, links, spec.lanes_per_direction)


def read_observation(sumo: ModuleType, lanes_per_direction: int, phase: int,
                     time_s: float) -> MovementObservation:
    """The movement counts now, read through libsumo: every vehicle on an approach edge with its
    route's exit and its speed, and the vehicles on each exit edge. The one place a runtime signal
    controller reads the simulation (the bridge's session and the learning environment alike)."""
    approaching = []
    exits = {}
    try:
        for arm in ARMS:
            for vid in sumo.edge.getLastStepVehicleIDs(f"{arm}_in"):
                route = sumo.vehicle.getRoute(vid)
                approaching.append((arm, route[-1][:-4], sumo.vehicle.getSpeed(vid)))
            exits[arm] = sumo.edge.getLastStepVehicleNumber(f"{arm}_out")
    except Exception as exc:  # libsumo's TraCIException
        raise SessionError(f"cannot read the approaches for the signal controller: {exc}") from exc
    return movement_observation(time_s, phase, lanes_per_direction, approaching, exits)
