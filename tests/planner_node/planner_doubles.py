"""Test doubles for the planner core: a deterministic low-level planner and a tiny crossing map.

``SpeedScaleDouble`` is a TEST double of ``LowLevelPlanner`` only (``dsip run`` uses the diffusion
sampler): it drives each row along its reference points with a constant acceleration (clipped to
0..speed limit), trying the accelerations in ``ACCELS`` from the fastest, and keeps the first whose
points keep out of all the row's disk constraints (the hardest braking when none does) - enough
for CBS to have something that reacts to constraints.
"""

from __future__ import annotations

import numpy as np

from dsip_ros import types as t
from planner_node.fallback import points_along
from planner_node.lowlevel import PlanningBatch

ACCELS = (2.0, 1.0, 0.0, -1.0, -2.0, -3.0, -4.5)


class SpeedScaleDouble:
    def __init__(self, accels=ACCELS) -> None:
        self.accels = accels
        self.calls: list[int] = []

    def plan(self, batch: PlanningBatch) -> np.ndarray:
        self.calls.append(batch.size)
        n_pts, dt = batch.num_points, batch.time_step_s
        out = np.zeros((batch.size, n_pts, 2))
        tt = np.arange(n_pts) * dt
        for b in range(batch.size):
            v0 = batch.start_speed_mps[b]
            vl = max(batch.speed_limit_mps[b], v0)
            ref = np.concatenate([batch.start_xy_m[b][None], batch.reference_xy_m[b][1:]])
            disks = batch.disks[b][batch.disk_mask[b]]
            chosen = None
            for acc in self.accels:
                v = np.clip(v0 + acc * tt, 0.0, vl)
                pts = points_along(ref, np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * dt)]))
                if all(
                    np.hypot(*(pts[int(h0):int(h1) + 1] - (cx, cy)).T).min() >= rho
                    for cx, cy, rho, h0, h1 in disks
                ):
                    chosen = pts
                    break
            out[b] = chosen if chosen is not None else pts
        return out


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
    other (no conflict zone, so no reservation ever holds a vehicle on them)."""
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
