"""The handover of a planned vehicle to SUMO's car-following at the end of its plan (pure).

A vehicle far enough into the last edge of its route is released to SUMO (``planner_node.
confirmation``). From then on SUMO's Krauss model drives it, with the minGap and tau the bridge
gives released vehicles (``sim_bridge.session.RELEASED_MIN_GAP_M`` / ``RELEASED_TAU_S``, which
``SUMO_MIN_GAP_M`` / ``SUMO_TAU_S`` here must equal; a test checks it). Krauss drives at most
its safe speed behind the vehicle ahead (continuous form, the leader braking as hard as the
follower may, ``decel``):

    v_safe = -tau b + sqrt((tau b)^2 + v_leader^2 + 2 b (gap - minGap))

What SUMO itself does (libsumo, a follower at 13 m/s handed to Krauss behind a leader;
``tests/planner_node/test_handover_sumo.py`` keeps the second half): behind a leader at the same
speed, 1.6-4 m ahead, the first step brakes 4.5-5.4 m/s^2 with tau 0.3 s and 0-4.2 m/s^2 with tau
0.1 s; closing in on a slower leader (12 m/s 2 m ahead, 10 m/s 4-6 m ahead) it brakes at its
emergency deceleration, 9 m/s^2, an abrupt deceleration in the metrics. A measured abrupt
deceleration (8-lane MedD, 1000 s, the only one of that run; a vehicle on its exit lane, SUMO's only emergency
braking off the junction and the entries in that run) was most likely such a release.
``handover_brake_mps2`` is the braking SUMO would need in the first step after a release (the
continuous form above asks at least what SUMO brakes, within 0.1 m/s^2, in all those cases). The
planner releases a vehicle only where it is at most ``RELEASE_MAX_BRAKE_MPS2`` and plans it further
otherwise, up to a last point where it is released anyway and counted
(``ConfirmationSettings.release_by_m``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

SUMO_DECEL_MPS2 = 4.5          # SUMO's passenger deceleration (Krauss brakes comfortably up to this)
SUMO_MIN_GAP_M = 1.5           # minGap of released vehicles (sim_bridge.session.RELEASED_MIN_GAP_M)
SUMO_TAU_S = 0.1               # tau of released vehicles (sim_bridge.session.RELEASED_TAU_S)
RELEASE_MAX_BRAKE_MPS2 = 3.0   # the hardest braking a release may hand SUMO


@dataclass(frozen=True)
class ExitGap:
    """A vehicle on the last edge of its route: where it is on its lane, and what is ahead."""

    into_lane_m: float         # arc length from the start of its lane
    gap_m: float               # bumper to bumper to the vehicle ahead on the lane (inf: none)
    leader_speed_mps: float    # that vehicle's speed (0 where not finite; inf: none)


def krauss_safe_speed_mps(gap_m: float, leader_speed_mps: float, tau_s: float = SUMO_TAU_S,
                          decel_mps2: float = SUMO_DECEL_MPS2, min_gap_m: float = SUMO_MIN_GAP_M) -> float:
    """Krauss's safe speed ``gap_m`` (bumper to bumper) behind a leader at ``leader_speed_mps``
    (inf with nothing ahead); 0 where the gap is already below what it needs to stop."""
    if not math.isfinite(gap_m):
        return math.inf
    tb = tau_s * decel_mps2
    disc = tb * tb + leader_speed_mps * leader_speed_mps + 2.0 * decel_mps2 * (gap_m - min_gap_m)
    return max(0.0, -tb + math.sqrt(disc)) if disc > 0 else 0.0


def handover_brake_mps2(gap: ExitGap, speed_mps: float, step_s: float) -> float:
    """The deceleration SUMO's car-following would need in the first step after a release (0: none)."""
    if step_s <= 0:
        raise ValueError(f"step_s must be > 0, got {step_s}")
    v = max(speed_mps, 0.0) if math.isfinite(speed_mps) else 0.0
    return max(0.0, (v - krauss_safe_speed_mps(gap.gap_m, gap.leader_speed_mps)) / step_s)
