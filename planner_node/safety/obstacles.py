"""The vehicles a query does not plan (excluded, or released to SUMO) as fixed obstacles for the walk
and the verification: each predicted straight on at its speed, a released one closing in on the
vehicle ahead braking as SUMO would (``planner_node.intake.handover``)."""

from __future__ import annotations

import numpy as np

from dsip_ros import types as t
from planner_node.coordination.conflicts import Bodies, body_disks
from planner_node.intake.handover import SUMO_DECEL_MPS2


def constant_velocity_prediction(state: t.VehicleState, n_points: int, dt_s: float,
                                 decel_mps2: float = 0.0) -> np.ndarray:
    """Straight along the heading at the current speed (braking at ``decel_mps2`` to a stop)."""
    v = max(state.speed_mps if np.isfinite(state.speed_mps) else 0.0, 0.0)
    h = state.heading_rad if np.isfinite(state.heading_rad) else 0.0
    tt = np.arange(n_points) * dt_s
    if decel_mps2 > 0:
        tt = np.minimum(tt, v / decel_mps2)
    k = v * tt - 0.5 * decel_mps2 * tt * tt
    return np.stack([state.x_m + k * np.cos(h), state.y_m + k * np.sin(h)], axis=-1)


def obstacles(states: list[t.VehicleState], n_points: int, dt_s: float, disks_per_vehicle: int,
              braking: frozenset[str] = frozenset()) -> Bodies | None:
    """The bodies of the vehicles with a finite position over the horizon (``braking``: the ids
    predicted braking at SUMO's deceleration), None when there are none."""
    states = [s for s in states if np.isfinite(s.x_m) and np.isfinite(s.y_m)]
    if not states:
        return None
    xy = np.stack([constant_velocity_prediction(s, n_points, dt_s,
                                                SUMO_DECEL_MPS2 if s.id in braking else 0.0) for s in states])
    heading = np.array([s.heading_rad if np.isfinite(s.heading_rad) else 0.0 for s in states])
    length = np.array([s.length_m if np.isfinite(s.length_m) and s.length_m > 0 else 5.0 for s in states])
    width = np.array([s.width_m if np.isfinite(s.width_m) and s.width_m > 0 else 1.8 for s in states])
    return body_disks(xy, np.repeat(heading[:, None], n_points, axis=1), length, width, disks_per_vehicle)
