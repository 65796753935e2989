"""netmap: every lane with its shape, connections followed through internal lanes, 12 movements."""

from __future__ import annotations

import itertools
import math

import pytest

from sim_bridge.errors import NetMapError
from sim_bridge.netmap import chain_polyline, load_intersection_map, movement_lane_chains, movements
from sim_bridge.scenario import ARMS, MOVEMENTS, movement_lanes, movement_target


def _point_in_polygon(x, y, poly) -> bool:
    inside = False
    for (x1, y1), (x2, y2) in zip(poly, poly[1:] + poly[:1], strict=True):
        if (y1 > y) != (y2 > y) and x < x1 + (y - y1) * (x2 - x1) / (y2 - y1):
            inside = not inside
    return inside


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_twelve_movements_with_connected_chains(make_scenario, n):
    files = make_scenario(lanes_per_direction=n, duration_s=60.0, controller="dsip")
    imap = load_intersection_map(files.net_file)
    mv = movements(imap)
    expected = {(f"{a}_in", f"{movement_target(a, m)}_out") for a in ARMS for m in MOVEMENTS}
    assert set(mv) == expected and len(mv) == 12
    chains = movement_lane_chains(imap)
    assert len(chains) == 4 * sum(len(movement_lanes(n, m)) for m in MOVEMENTS)
    for chain in chains:
        assert chain[0].endswith(tuple(f"_in_{k}" for k in range(n)))
        assert all(lane.startswith(":") for lane in chain[1:-1]) and len(chain) >= 3
        assert not chain[-1].startswith(":")
        for a, b in itertools.pairwise(chain):
            assert b in imap.lane(a).allowed_next_lanes
            end = imap.lane(a).centerline_xy_m[-1]
            start = imap.lane(b).centerline_xy_m[0]
            assert math.dist(end, start) < 0.05, (a, b, end, start)   # geometrically continuous
        poly = chain_polyline(imap, chain)
        assert len(poly) >= 4


def test_lanes_shapes_bounds_and_conflict_area(make_scenario):
    files = make_scenario(lanes_per_direction=3, duration_s=60.0, controller="dsip")
    imap = load_intersection_map(files.net_file)
    ids = {lane.lane_id for lane in imap.lanes}
    assert any(i.startswith(":") for i in ids) and "N_in_0" in ids and "W_out_2" in ids
    min_x, min_y, max_x, max_y = imap.bounds_m
    for lane in imap.lanes:
        assert len(lane.centerline_xy_m) >= 2
        assert all(math.isfinite(c) for p in lane.centerline_xy_m for c in p)
        assert all(min_x <= x <= max_x and min_y <= y <= max_y for x, y in lane.centerline_xy_m)
        assert lane.width_m == pytest.approx(3.5)
        assert 0 < lane.speed_limit_mps <= 13.89 + 1e-9
    assert imap.lane("N_in_0").speed_limit_mps == pytest.approx(13.89)
    for _eid, lanes in imap.edges:
        assert [imap.lane(lid).index for lid in lanes] == list(range(len(lanes)))   # rightmost first
    assert imap.edge_lanes("N_in") == ("N_in_0", "N_in_1", "N_in_2")
    poly = list(imap.conflict_area_xy_m)
    assert len(poly) >= 4 and _point_in_polygon(0.0, 0.0, poly)
    assert not _point_in_polygon(0.0, 100.0, poly)
    assert imap.network_id == files.directory.name


def test_lane_zero_is_rightmost(make_scenario):
    imap = load_intersection_map(make_scenario(lanes_per_direction=3, duration_s=60.0).net_file)
    # N_in runs south (towards -y): its right-hand side is west (-x), so lane 0 has the smallest x
    xs = [imap.lane(f"N_in_{k}").centerline_xy_m[0][0] for k in range(3)]
    assert xs == sorted(xs)


def test_unreadable_network_is_a_netmap_error(tmp_path):
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='e'><lane id='e_0' index='0' shape='oops'/></edge></net>")
    with pytest.raises(NetMapError, match="e_0"):
        load_intersection_map(bad)
    with pytest.raises(NetMapError):
        load_intersection_map(tmp_path / "missing.net.xml")
