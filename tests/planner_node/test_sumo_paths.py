"""route_lane_chain / reference_path on a generated SUMO net (sim_bridge + netconvert)."""

import itertools

import numpy as np
import pytest

from planner_node.prior.paths import arc_lengths, reference_path, route_lane_chain

scenario = pytest.importorskip("sim_bridge.scenario")
netmap = pytest.importorskip("sim_bridge.netmap")


@pytest.fixture(scope="module")
def imap():
    files = scenario.generate_scenario(scenario.ScenarioSpec.from_layout(4))
    return netmap.load_intersection_map(files.net_file)


def test_route_chain_matches_every_movement(imap):
    chains = netmap.movement_lane_chains(imap)
    assert chains
    for chain in chains:
        entry, exit_ = imap.lane(chain[0]), imap.lane(chain[-1])
        got = route_lane_chain(imap, chain[0], (entry.edge_id, exit_.edge_id), 0)
        assert got == chain
        for a, b in itertools.pairwise(got):  # consecutive lanes touch
            end = np.asarray(imap.lane(a).centerline_xy_m[-1])
            assert np.linalg.norm(end - np.asarray(imap.lane(b).centerline_xy_m[0])) < 1.0
        path = reference_path(imap, got)
        lengths = sum(arc_lengths(np.asarray(imap.lane(x).centerline_xy_m))[-1] for x in got)
        assert arc_lengths(path)[-1] == pytest.approx(lengths, abs=3.0)
