"""What each controller needs from the scenario, in one place.

- ``fixed-time``: junction ``traffic_light`` with the static 4-phase program of Table II (loaded as an
  additional file); right turns are ``uncontrolled`` (always green); SUMO drives every vehicle.
- ``sumo-unregulated``: junction ``unregulated``, SUMO drives every vehicle ("all vehicles may pass
  without braking"): the collision risk of the seed's Fig. 1a.
- ``dsip``: junction ``unregulated`` as in the seed; the planner drives vehicles through executor
  commands (moveToXY), SUMO's car-following is the fallback.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ControllerProfile:
    name: str
    junction_type: str          # SUMO junction type of the generated network
    signal_program: bool        # the Table II tlLogic is loaded
    planner_driven: bool        # vehicles follow planner trajectories (executors send commands)
    description: str


PROFILES: dict[str, ControllerProfile] = {
    "fixed-time": ControllerProfile(
        "fixed-time", "traffic_light", True, False,
        "Table II 4-phase fixed-time signal (left 20 s, straight 40 s, right always green)"),
    "sumo-unregulated": ControllerProfile(
        "sumo-unregulated", "unregulated", False, False,
        "unregulated junction driven by SUMO itself (no right of way: the seed's Fig. 1a)"),
    "dsip": ControllerProfile(
        "dsip", "unregulated", False, True,
        "unregulated junction, vehicles driven by the DSIP planner through executor commands"),
}


def controller_profile(name: str) -> ControllerProfile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}: choose one of {', '.join(PROFILES)}") from None
