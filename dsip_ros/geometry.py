"""Heading conventions, in one place.

SUMO (TraCI ``vehicle.getAngle`` / ``moveToXY``): degrees, clockwise, 0 = north (+y).
dsip-ros and ROS REP 103: radians, counter-clockwise, 0 = east (+x), wrapped to (-pi, pi].
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle_rad(angle_rad: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    wrapped = math.atan2(math.sin(angle_rad), math.cos(angle_rad))
    return math.pi if wrapped == -math.pi else wrapped


def sumo_deg_to_heading_rad(sumo_angle_deg: float) -> float:
    """SUMO angle (deg, clockwise from north) -> heading (rad, CCW from east)."""
    return wrap_angle_rad(math.radians(90.0 - sumo_angle_deg))


def heading_rad_to_sumo_deg(heading_rad: float) -> float:
    """Heading (rad, CCW from east) -> SUMO angle (deg, clockwise from north) in [0, 360)."""
    return (90.0 - math.degrees(heading_rad)) % 360.0


def headings_from_points_rad(xy_m: np.ndarray) -> np.ndarray:
    """Heading of each point of a (..., T, 2) polyline from the direction to its next point.

    The last point takes the previous segment's heading. Points that do not move keep the
    heading of the previous moving segment (0 when the polyline never moves).
    """
    xy = np.asarray(xy_m, dtype=float)
    if xy.shape[-1] != 2 or xy.shape[-2] < 2:
        raise ValueError(f"expected (..., T>=2, 2) points, got shape {xy.shape}")
    d = np.diff(xy, axis=-2)
    heading = np.arctan2(d[..., 1], d[..., 0])
    moving = np.hypot(d[..., 0], d[..., 1]) > 1e-6
    # forward-fill headings of stationary segments
    idx = np.where(moving, np.arange(d.shape[-2]), 0)
    np.maximum.accumulate(idx, axis=-1, out=idx)
    filled = np.take_along_axis(heading, idx, axis=-1)
    filled = np.where(np.take_along_axis(moving, idx, axis=-1), filled, 0.0)
    return np.concatenate([filled, filled[..., -1:]], axis=-1)
