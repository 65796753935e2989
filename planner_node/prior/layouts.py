"""Which geometries the prior is trained and evaluated on.

Training (``training_paths``): synthetic 4-leg junctions with 1..4 lanes per direction, lane widths
3.0/3.2/3.5 m and junction corner margins 1/2/4 m (turn radii from ~4 m to ~20 m), every movement.
Held out (``heldout_paths``): 5 lanes per direction, 3.6 m lanes, 3 m margin, rotated by 0.5 rad and
with 120 m approaches — a lane count, width, orientation and approach length never seen in training.
``sumo_paths(layout)`` gives the movement polylines of a generated SUMO net (sim_bridge) when
available, for evaluation on the real deployment geometry.
"""

from __future__ import annotations

import numpy as np

from planner_node.prior.paths import SyntheticLayout, reference_path, synthetic_movements

TRAIN_LANES = (1, 2, 3, 4)
TRAIN_WIDTHS_M = (3.0, 3.2, 3.5)
TRAIN_MARGINS_M = (1.0, 2.0, 4.0)
HELDOUT_LAYOUT = SyntheticLayout(
    lanes_per_direction=5, lane_width_m=3.6, approach_length_m=120.0, rotation_rad=0.5, corner_margin_m=3.0
)


def training_layouts() -> list[SyntheticLayout]:
    return [
        SyntheticLayout(lanes_per_direction=n, lane_width_m=w, corner_margin_m=m)
        for n in TRAIN_LANES for w in TRAIN_WIDTHS_M for m in TRAIN_MARGINS_M
    ]


def paths_of(layouts: list[SyntheticLayout]) -> tuple[list[np.ndarray], list[float], list[str]]:
    """(polylines, junction-entry arc lengths, names) of every movement of the layouts."""
    paths, junction, names = [], [], []
    for lay in layouts:
        for name, poly in synthetic_movements(lay):
            paths.append(poly)
            junction.append(lay.approach_length_m)
            names.append(f"n{lay.lanes_per_direction}_w{lay.lane_width_m}_m{lay.corner_margin_m}_{name}")
    return paths, junction, names


def training_paths() -> tuple[list[np.ndarray], list[float], list[str]]:
    return paths_of(training_layouts())


def heldout_paths() -> tuple[list[np.ndarray], list[float], list[str]]:
    return paths_of([HELDOUT_LAYOUT])


def sumo_paths(layout: int) -> tuple[list[np.ndarray], list[float], list[str]]:
    """Movement polylines of the generated SUMO net for ``--layout`` 4/6/8 (needs sim_bridge + SUMO)."""
    from sim_bridge.netmap import load_intersection_map, movement_lane_chains
    from sim_bridge.scenario import ScenarioSpec, generate_scenario

    files = generate_scenario(ScenarioSpec.from_layout(layout))
    imap = load_intersection_map(files.net_file)
    paths, junction, names = [], [], []
    for chain in movement_lane_chains(imap):
        paths.append(reference_path(imap, chain))
        entry = np.asarray(imap.lane(chain[0]).centerline_xy_m, dtype=float)
        junction.append(float(np.sum(np.linalg.norm(np.diff(entry, axis=0), axis=1))))
        names.append("->".join(chain))
    return paths, junction, names
