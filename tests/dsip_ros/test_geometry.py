from __future__ import annotations

import math

import numpy as np
import pytest

from dsip_ros import geometry


@pytest.mark.parametrize(
    ("sumo_deg", "heading_rad"),
    [(0.0, math.pi / 2), (90.0, 0.0), (180.0, -math.pi / 2), (270.0, math.pi)],
)
def test_sumo_angle_conventions(sumo_deg: float, heading_rad: float) -> None:
    # SUMO: 0 = north, 90 = east (clockwise); REP 103: 0 = east, +pi/2 = north
    assert geometry.sumo_deg_to_heading_rad(sumo_deg) == pytest.approx(heading_rad)
    assert geometry.heading_rad_to_sumo_deg(heading_rad) == pytest.approx(sumo_deg % 360.0)


def test_round_trip_many_angles() -> None:
    for deg in np.linspace(0, 359.9, 97):
        back = geometry.heading_rad_to_sumo_deg(geometry.sumo_deg_to_heading_rad(float(deg)))
        assert back == pytest.approx(deg, abs=1e-9)


def test_wrap_angle_range() -> None:
    for a in np.linspace(-20, 20, 101):
        w = geometry.wrap_angle_rad(float(a))
        assert -math.pi < w <= math.pi
        assert math.cos(w) == pytest.approx(math.cos(a)) and math.sin(w) == pytest.approx(math.sin(a))


def test_headings_from_points_forward_fills_stops() -> None:
    pts = np.array([[0, 0], [1, 0], [1, 0], [1, 1]], dtype=float)
    h = geometry.headings_from_points_rad(pts)
    assert h.shape == (4,)
    assert h[0] == pytest.approx(0.0)
    assert h[1] == pytest.approx(0.0)  # stationary segment keeps the previous heading
    assert h[2] == pytest.approx(math.pi / 2)
    assert h[3] == pytest.approx(math.pi / 2)


def test_headings_reject_bad_shape() -> None:
    with pytest.raises(ValueError, match="expected"):
        geometry.headings_from_points_rad(np.zeros((1, 2)))
