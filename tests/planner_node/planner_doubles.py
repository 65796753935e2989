"""Test doubles for the planner core: a deterministic profile sampler, tiny crossing maps and
scenes of queued bodies.

``ProfileDouble`` is a TEST double of the window-conditioned profile sampler only (``dsip run``
uses the diffusion prior): each query's progress s(t) is driven at a constant acceleration from
its start speed (clipped to 0..its speed limit): the one that reaches the query's window position
at the window's time, else (when that runs into one of the query's space-time boxes) the first of
the harder ones in ``ACCELS`` that stays out of all of them (the hardest braking when none does) -
enough for the windows to be kept and for CBS to have something that reacts to constraints.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from dsip_ros import types as t
from planner_node.coordination.conflicts import Bodies, body_disks, trajectory_headings

ACCELS = (2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.5)
HORIZON_POINTS, TIME_STEP_S = 64, 0.1


@dataclass(frozen=True)
class DoubleSamples:
    best_s_m: np.ndarray      # (B, T) progress along each query's path


class ProfileDouble:
    def __init__(self, accels=ACCELS, samples_per_query: int = 1) -> None:
        self.accels = accels
        self.samples_per_query = samples_per_query
        self.calls: list[list] = []       # the queries of every call (the retries' double records its own)

    def with_samples_per_query(self, samples_per_query: int) -> ProfileDouble:
        twin = copy.copy(self)
        twin.samples_per_query = samples_per_query
        return twin

    def profile(self, query) -> np.ndarray:
        tt = np.arange(HORIZON_POINTS) * TIME_STEP_S
        v0, v_max = max(query.v0_mps, 0.0), max(query.v_max_mps, query.v0_mps)
        t_w, s_w, _ = query.window
        to_window = float(np.clip(2 * (s_w - v0 * t_w) / t_w ** 2, min(self.accels), max(self.accels)))
        s = None
        for acc in (to_window, *(a for a in self.accels if a < to_window)):
            v = np.clip(v0 + acc * tt, 0.0, v_max)
            s = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * TIME_STEP_S)])
            if not any(((tt >= t0) & (tt <= t1) & (s >= lo) & (s <= hi)).any()
                       for t0, t1, lo, hi in query.boxes):
                break
        return s

    def sample(self, queries) -> DoubleSamples:
        self.calls.append(list(queries))
        return DoubleSamples(best_s_m=np.stack([self.profile(q) for q in queries]))


def lane(lane_id, edge_id, pts, nxt=(), width=3.2, speed=13.89, index=0) -> t.LaneShape:
    return t.LaneShape(lane_id=lane_id, edge_id=edge_id, index=index, width_m=width, speed_limit_mps=speed,
                       centerline_xy_m=tuple(tuple(map(float, p)) for p in pts),
                       allowed_next_lanes=tuple(nxt))


def crossing_map() -> t.IntersectionMap:
    """West->east and south->north single lanes crossing at the origin (junction box +-5 m)."""
    lanes = (
        lane("w_0", "w", [(-100, -1.6), (-5, -1.6)], [":c_0_0"]),
        lane(":c_0_0", ":c_0", [(-5, -1.6), (5, -1.6)], ["e_0"]),
        lane("e_0", "e", [(5, -1.6), (100, -1.6)]),
        lane("s_0", "s", [(1.6, -100), (1.6, -5)], [":c_1_0"]),
        lane(":c_1_0", ":c_1", [(1.6, -5), (1.6, 5)], ["n_0"]),
        lane("n_0", "n", [(1.6, 5), (1.6, 100)]),
    )
    edges = (("w", ("w_0",)), (":c_0", (":c_0_0",)), ("e", ("e_0",)), ("s", ("s_0",)), (":c_1", (":c_1_0",)),
             ("n", ("n_0",)))
    return t.IntersectionMap(network_id="crossing", lanes=lanes, edges=edges, bounds_m=(-100, -100, 100, 100),
                             conflict_area_xy_m=((-5, -5), (5, -5), (5, 5), (-5, 5)))


def apart_map() -> t.IntersectionMap:
    """Two opposite straights 10 m apart through one junction box: neither movement crosses the
    other (no conflict zone, so no window is ever booked on them)."""
    lanes = (
        lane("w_0", "w", [(-100, -5), (-5, -5)], [":c_0_0"]),
        lane(":c_0_0", ":c_0", [(-5, -5), (5, -5)], ["e_0"]),
        lane("e_0", "e", [(5, -5), (100, -5)]),
        lane("x_0", "x", [(100, 5), (5, 5)], [":c_1_0"]),
        lane(":c_1_0", ":c_1", [(5, 5), (-5, 5)], ["y_0"]),
        lane("y_0", "y", [(-5, 5), (-100, 5)]),
    )
    edges = (("w", ("w_0",)), (":c_0", (":c_0_0",)), ("e", ("e_0",)), ("x", ("x_0",)), (":c_1", (":c_1_0",)),
             ("y", ("y_0",)))
    return t.IntersectionMap(network_id="apart", lanes=lanes, edges=edges, bounds_m=(-100, -100, 100, 100),
                             conflict_area_xy_m=((-5, -10), (5, -10), (5, 10), (-5, 10)))


def west(vid: str, x: float, speed: float = 10.0) -> t.VehicleState:
    return t.VehicleState(id=vid, x_m=x, y_m=-1.6, heading_rad=0.0, speed_mps=speed, accel_mps2=0.0,
                          lane_id="w_0", route_edges=("w", "e"), route_index=0)


def south(vid: str, y: float, speed: float = 10.0) -> t.VehicleState:
    return t.VehicleState(id=vid, x_m=1.6, y_m=y, heading_rad=np.pi / 2, speed_mps=speed, accel_mps2=0.0,
                          lane_id="s_0", route_edges=("s", "n"), route_index=0)


def snapshot(*vehicles: t.VehicleState, step: int = 0) -> t.StateSnapshot:
    return t.StateSnapshot(step=step, time_s=step * 0.1, step_length_s=0.1, vehicles=tuple(vehicles))


def queued_bodies(seed: int, n_lanes: int = 4, per_lane: int = 6) -> Bodies:
    """Queues on parallel lanes 3.2 m apart: bumper gaps of 0.5-3 m, each vehicle standing from
    the start, or creeping then standing from a random step, or braking to a stop (so many steps
    repeat the step before bit for bit, and many pairs start closer than ``gap_m``)."""
    rng = np.random.default_rng(seed)
    tt_grid = np.arange(HORIZON_POINTS) * TIME_STEP_S
    xy, heads, lengths, widths = [], [], [], []
    for lane in range(n_lanes):
        x = rng.uniform(-5, 5)
        for _ in range(per_lane):
            length = rng.uniform(4.0, 6.0)
            kind = rng.integers(3)
            if kind == 0:                  # standing all along
                travel = np.zeros(HORIZON_POINTS)
            elif kind == 1:                # creeping, then standing from step k
                k = rng.integers(1, HORIZON_POINTS)
                travel = np.minimum(tt_grid, tt_grid[k]) * rng.uniform(0.2, 2.0)
            else:                          # braking from v to a stop
                v, b = rng.uniform(1, 6), rng.uniform(1, 4)
                tt = np.minimum(tt_grid, v / b)
                travel = v * tt - 0.5 * b * tt * tt
            front = np.stack([x + travel, np.full(HORIZON_POINTS, 3.2 * lane + rng.normal(0, 0.05))], -1)
            xy.append(front)
            heads.append(0.0)
            lengths.append(length)
            widths.append(rng.uniform(1.6, 2.0))
            x -= length + rng.uniform(0.5, 3.0)
    xy, lengths, widths = np.array(xy), np.array(lengths), np.array(widths)
    return body_disks(xy, trajectory_headings(xy, np.array(heads), lengths), lengths, widths)
