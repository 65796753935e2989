"""What each controller needs from the scenario, in one place.

- ``fixed-time``: junction ``traffic_light`` with the static 4-phase program of Table II (loaded as an
  additional file); right turns are ``uncontrolled`` (always green); SUMO drives every vehicle.
- ``actuated``: the same junction and phases as a SUMO gap-based actuated tlLogic (green extended
  while detectors see short gaps, within a minimum and a maximum; ``scenario.SignalPlan``).
- ``max-pressure``, ``mplight``, ``colight``: the same junction; every step the
  bridge asks the controller (``sim_bridge.signals``) for the signal state and sets it through
  libsumo. Table II's phases with 3 s amber and 2 s all-red on every switch.
- ``sumo-unregulated``: junction ``unregulated``, SUMO drives every vehicle ("all vehicles may pass
  without braking"): the collision risk of the seed's Fig. 1a.
- ``dsip``: junction ``unregulated`` as in the seed; the planner drives vehicles through executor
  commands (moveToXY), SUMO's car-following is the fallback.
"""

from __future__ import annotations

from dataclasses import dataclass

SIGNAL_PROGRAM = "program"    # SUMO runs the loaded tlLogic
SIGNAL_RUNTIME = "runtime"    # sim_bridge.signals decides each step
SIGNAL_NONE = "none"


@dataclass(frozen=True)
class ControllerProfile:
    name: str
    junction_type: str          # SUMO junction type of the generated network
    signal: str                 # SIGNAL_PROGRAM, SIGNAL_RUNTIME or SIGNAL_NONE
    planner_driven: bool        # vehicles follow planner trajectories (executors send commands)
    description: str

    @property
    def signal_program(self) -> bool:
        """A tlLogic file (Table II's phases) is loaded for SUMO to run."""
        return self.signal == SIGNAL_PROGRAM


PROFILES: dict[str, ControllerProfile] = {
    "fixed-time": ControllerProfile(
        "fixed-time", "traffic_light", SIGNAL_PROGRAM, False,
        "Table II 4-phase fixed-time signal (left 20 s, straight 40 s, right always green)"),
    "actuated": ControllerProfile(
        "actuated", "traffic_light", SIGNAL_PROGRAM, False,
        "SUMO gap-based actuated signal over Table II's 4 phases (green 6..50 s, max gap 3 s)"),
    "max-pressure": ControllerProfile(
        "max-pressure", "traffic_light", SIGNAL_RUNTIME, False,
        "max-pressure (Varaiya 2013): after a minimum green, the phase of the largest pressure"),
    "mplight": ControllerProfile(
        "mplight", "traffic_light", SIGNAL_RUNTIME, False,
        "MPLight (Chen et al. 2020): pressure state and reward, FRAP phase competition, DQN"),
    "colight": ControllerProfile(
        "colight", "traffic_light", SIGNAL_RUNTIME, False,
        "CoLight (Wei et al. 2019): graph attention over the neighbourhood (itself here), DQN"),
    "sumo-unregulated": ControllerProfile(
        "sumo-unregulated", "unregulated", SIGNAL_NONE, False,
        "unregulated junction driven by SUMO itself (no right of way: the seed's Fig. 1a)"),
    "dsip": ControllerProfile(
        "dsip", "unregulated", SIGNAL_NONE, True,
        "unregulated junction, vehicles driven by the DSIP planner through executor commands"),
}


def controller_profile(name: str) -> ControllerProfile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}: choose one of {', '.join(PROFILES)}") from None
