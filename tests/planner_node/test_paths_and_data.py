"""Reference paths, arc-length resampling, lane chains of a route, and the training data."""

import math

import numpy as np
import pytest

from dsip_ros.types import IntersectionMap, LaneShape
from planner_node.prior.data import PROFILE_KINDS, generate_dataset
from planner_node.prior.paths import (
    PathError,
    SyntheticLayout,
    arc_lengths,
    points_at_arc_lengths,
    project_onto_path,
    reference_path,
    resample_by_arc_length,
    route_lane_chain,
    synthetic_movements,
)
from planner_node.prior.representation import PriorSpec, to_local, to_world


def tiny_map() -> IntersectionMap:
    lanes = (
        LaneShape("in_0", "in", 0, 3.2, 13.89, ((-50.0, -1.6), (-5.0, -1.6)), (":C_0_0", ":C_1_0")),
        LaneShape(":C_0_0", ":C_0", 0, 3.2, 13.89, ((-5.0, -1.6), (5.0, -1.6)), ("out_0",)),
        LaneShape(":C_1_0", ":C_1", 0, 3.2, 8.0, ((-5.0, -1.6), (-1.6, -5.0)), ("down_0",)),
        LaneShape("out_0", "out", 0, 3.2, 13.89, ((5.0, -1.6), (50.0, -1.6)), ()),
        LaneShape("down_0", "down", 0, 3.2, 13.89, ((-1.6, -5.0), (-1.6, -50.0)), ()),
    )
    edges = (("in", ("in_0",)), ("out", ("out_0",)), ("down", ("down_0",)))
    return IntersectionMap("tiny", lanes, edges, (-50.0, -50.0, 50.0, 50.0))


def test_route_chain_and_reference_path():
    imap = tiny_map()
    chain = route_lane_chain(imap, "in_0", ("in", "down"), 0)
    assert chain == ("in_0", ":C_1_0", "down_0")
    assert route_lane_chain(imap, "in_0", ("in", "out"), 0) == ("in_0", ":C_0_0", "out_0")
    path = reference_path(imap, chain)
    assert path.shape == (4, 2)  # the shared end/start points are merged
    np.testing.assert_allclose(path[0], [-50.0, -1.6])
    np.testing.assert_allclose(path[-1], [-1.6, -50.0])
    with pytest.raises(PathError, match="nope"):
        reference_path(imap, ("in_0", "nope"))


def test_arc_length_resampling_and_projection():
    path = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    assert arc_lengths(path)[-1] == pytest.approx(20.0)
    res = resample_by_arc_length(path, 1.0)
    assert len(res) == 21
    np.testing.assert_allclose(np.linalg.norm(np.diff(res, axis=0), axis=1), 1.0, atol=1e-9)
    np.testing.assert_allclose(points_at_arc_lengths(path, np.array([-2.0, 15.0, 22.0])),
                               [[-2.0, 0.0], [10.0, 5.0], [10.0, 12.0]])
    s, lat = project_onto_path(path, np.array([[5.0, 1.0], [11.0, 4.0]]))
    np.testing.assert_allclose(s, [5.0, 14.0])
    np.testing.assert_allclose(lat, [1.0, -1.0])
    with pytest.raises(PathError):
        resample_by_arc_length(np.array([[1.0, 1.0], [1.0, 1.0]]), 1.0)


def test_synthetic_movements_turn_by_90_degrees():
    for name, poly in synthetic_movements(SyntheticLayout(lanes_per_direction=3, rotation_rad=0.4)):
        d0, d1 = poly[1] - poly[0], poly[-1] - poly[-2]
        turn = math.degrees(math.atan2(d0[0] * d1[1] - d0[1] * d1[0], d0 @ d1))
        expected = {"straight": 0.0, "left": 90.0, "right": -90.0}[name.split("_")[1]]
        assert turn == pytest.approx(expected, abs=1e-6), name


def test_frames_round_trip():
    rng = np.random.default_rng(0)
    xy = rng.normal(size=(5, 7, 2)) * 30
    origin = rng.normal(size=(5, 2)) * 100
    heading = rng.uniform(-math.pi, math.pi, size=5)
    np.testing.assert_allclose(to_world(to_local(xy, origin, heading), origin, heading), xy, atol=1e-9)


def test_dataset_is_feasible_and_deterministic():
    spec = PriorSpec()
    paths = [p for _, p in synthetic_movements(SyntheticLayout(lanes_per_direction=2))]
    a = generate_dataset(paths, 3000, spec, seed=5, junction_arc_lengths_m=[200.0] * len(paths))
    b = generate_dataset(paths, 3000, spec, seed=5, junction_arc_lengths_m=[200.0] * len(paths))
    np.testing.assert_array_equal(a.local_xy_m, b.local_xy_m)
    assert set(np.unique(a.kind_index)) == set(range(len(PROFILE_KINDS)))
    v = a.speeds_mps
    assert v.min() >= 0.0 and v.max() <= spec.v_max_mps + 1e-9
    along = np.diff(v, axis=1) / spec.dt_s
    assert along.max() <= spec.accel_max_mps2 + 1e-6
    assert along.min() >= -spec.decel_max_mps2 - 1e-6
    np.testing.assert_allclose(a.local_xy_m[:, 0], 0.0, atol=1e-4)  # the start frame's origin
    c = generate_dataset(paths, 3000, spec, seed=6, junction_arc_lengths_m=[200.0] * len(paths))
    assert not np.allclose(a.local_xy_m, c.local_xy_m)
