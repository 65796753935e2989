"""Evaluation of sampled trajectories: held-out queries and quality metrics (bench + model card).

``eval_queries(paths, junction, n, seed)`` draws start/goal pairs from the data generator with a
seed different from training (goals are the end points of feasible trajectories, so they are
reachable), ``disk_queries`` adds one collision disk per vehicle on its own feasible trajectory
(centred 1.5 m beside it ahead in time, radius 2 m, window of 8 steps) so guidance must bend around
it, and ``trajectory_metrics`` computes, from world-frame samples (B, H, 2):

- goal error (m) at the last waypoint, lane deviation (distance of each waypoint to the reference
  polyline, mean and max), max acceleration and jerk (finite differences of positions, 2-D norm),
  speed-limit violations (waypoint steps faster than v_max + 0.1 m/s tolerance, counted), disk
  violations (waypoints inside an active disk by more than 0.05 m, counted).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dsip_ros.types import DiskConstraint
from planner_node.guidance import disk_violations, lane_distance
from planner_node.prior.data import generate_dataset
from planner_node.prior.paths import resample_by_arc_length
from planner_node.prior.representation import PriorSpec
from planner_node.sampling import VehicleQuery, pack_disks

SPEED_TOLERANCE_MPS = 0.1
DISK_TOLERANCE_M = 0.05


def eval_queries(
    paths: Sequence[np.ndarray], junction: Sequence[float], n: int, seed: int, spec: PriorSpec | None = None
) -> tuple[list[VehicleQuery], np.ndarray]:
    """(queries, reference trajectories (n, H, 2) world) for n held-out start/goal pairs."""
    spec = spec or PriorSpec()
    data = generate_dataset(paths, n, spec, seed, junction_arc_lengths_m=junction)
    queries = []
    for i in range(n):
        queries.append(VehicleQuery(
            vehicle_id=f"veh{i}",
            start_xy_m=(float(data.origin_xy_m[i, 0]), float(data.origin_xy_m[i, 1])),
            heading_rad=float(data.heading_rad[i]),
            speed_mps=float(data.speeds_mps[i, 0]),
            goal_xy_m=(float(data.world_xy_m[i, -1, 0]), float(data.world_xy_m[i, -1, 1])),
            reference_path_xy_m=paths[int(data.path_index[i])],
        ))
    return queries, data.world_xy_m


def with_disks(queries: list[VehicleQuery], reference: np.ndarray, seed: int) -> list[VehicleQuery]:
    """Each query gets one disk (radius 2 m) 1.5 m beside its reference trajectory at a random time."""
    rng = np.random.default_rng(seed)
    out = []
    for q, ref in zip(queries, reference, strict=True):
        h = int(rng.integers(20, 50))
        d = ref[h + 1] - ref[h - 1]
        nrm = np.linalg.norm(d)
        if nrm < 0.5:  # (nearly) standing: put the disk ahead in the direction of travel
            d = np.array([np.cos(q.heading_rad), np.sin(q.heading_rad)])
            nrm = 1.0
        left = np.array([-d[1], d[0]]) / nrm
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        c = ref[h] + side * 1.5 * left
        disk = DiskConstraint(center_xy_m=(float(c[0]), float(c[1])), radius_m=2.0,
                              h_start=h - 4, h_end=h + 4)
        out.append(VehicleQuery(q.vehicle_id, q.start_xy_m, q.heading_rad, q.speed_mps, q.goal_xy_m,
                                q.reference_path_xy_m, (disk,), q.warm_xy_m))
    return out


def trajectory_metrics(
    traj_xy_m: np.ndarray, queries: Sequence[VehicleQuery], spec: PriorSpec | None = None
) -> dict:
    spec = spec or PriorSpec()
    x = np.asarray(traj_xy_m, dtype=float)
    goal = np.array([q.goal_xy_m for q in queries])
    goal_err = np.linalg.norm(x[:, -1] - goal, axis=1)
    lanes = [resample_by_arc_length(q.reference_path_xy_m, 0.5) for q in queries]
    nmax = max(len(p) for p in lanes)
    padded = np.stack([np.concatenate([p, np.repeat(p[-1:], nmax - len(p), axis=0)]) for p in lanes])
    # only the part of the path near the trajectory matters: crop per vehicle around the start
    dev = lane_distance(torch.tensor(x, dtype=torch.float64), torch.tensor(padded)).numpy()
    vel = np.diff(x, axis=1) / spec.dt_s
    speed = np.linalg.norm(vel, axis=2)
    acc = np.diff(vel, axis=1) / spec.dt_s
    jerk = np.diff(acc, axis=1) / spec.dt_s
    disks = pack_disks([q.disks for q in queries])
    dv = 0
    if disks.shape[1]:
        dv = int(disk_violations(torch.tensor(x), torch.tensor(disks), DISK_TOLERANCE_M).sum())
    return {
        "n": len(queries),
        "goal_error_m": float(goal_err.mean()),
        "goal_error_p95_m": float(np.percentile(goal_err, 95)),
        "lane_deviation_mean_m": float(dev.mean()),
        "lane_deviation_max_m": float(dev.max()),
        "max_accel_mps2": float(np.linalg.norm(acc, axis=2).max()),
        "p95_max_accel_mps2": float(np.percentile(np.linalg.norm(acc, axis=2).max(axis=1), 95)),
        "max_jerk_mps3": float(np.linalg.norm(jerk, axis=2).max()),
        "p95_max_jerk_mps3": float(np.percentile(np.linalg.norm(jerk, axis=2).max(axis=1), 95)),
        "max_speed_mps": float(speed.max()),
        "speed_limit_violations": int((speed > spec.v_max_mps + SPEED_TOLERANCE_MPS).sum()),
        "disk_violations": dv,
    }
