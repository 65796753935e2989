"""Seeded, vectorised training data: kinematically feasible trajectories along movement polylines.

Each sample picks a movement polyline, a start arc length ``s0`` (mostly within 100 m before to 30 m
after the junction entry, so turns are in view) and a speed profile, then places ``H`` waypoints at
``dt_s`` along the polyline. Speed profiles come from a target-speed tracker with per-sample gain,
acceleration cap (<= 2.6 m/s^2, SUMO's passenger default) and deceleration cap (<= 4.5 m/s^2), with
a first-order lag on the acceleration (tau 0.3 s) so jerk stays bounded; speeds stay in
[0, 13.89] m/s. Profile kinds (``PROFILE_KINDS``): cruise, brake to a stop, start from a stop,
slow-down-and-go, follow (random target changes), standing. A small lateral start offset
(sigma 0.15 m, decaying with tau 0.8 s) and heading jitter (sigma 1 deg) make the model robust to
vehicles slightly off their reference path.

``generate_dataset(paths, n, spec, seed)`` returns a :class:`TrajectoryDataset` of start-frame
trajectories, conditioning vectors and metadata; the same seed gives identical arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner_node.prior.paths import arc_lengths, headings_at_arc_lengths, points_at_arc_lengths
from planner_node.prior.representation import PriorSpec, build_condition, to_local

PROFILE_KINDS = ("cruise", "brake_to_stop", "start_from_stop", "slow_and_go", "follow", "standing")
PROFILE_WEIGHTS = (0.22, 0.18, 0.18, 0.18, 0.19, 0.05)


@dataclass(frozen=True, eq=False)
class TrajectoryDataset:
    """Arrays of one generated data set (N samples)."""

    local_xy_m: np.ndarray    # (N, H, 2) start-frame trajectories
    cond: np.ndarray          # (N, cond_dim) float32
    world_xy_m: np.ndarray    # (N, H, 2)
    origin_xy_m: np.ndarray   # (N, 2)
    heading_rad: np.ndarray   # (N,)
    speeds_mps: np.ndarray    # (N, H)
    path_index: np.ndarray    # (N,) index into the path list used
    kind_index: np.ndarray    # (N,) index into PROFILE_KINDS

    def __len__(self) -> int:
        return int(self.local_xy_m.shape[0])


CURVE_LAT_ACCEL_MPS2 = 4.0   # lateral acceleration behind the curve speed cap (scaled per sample)
CURVE_DECEL_MPS2 = 2.0       # deceleration used to slow down ahead of a curve


def curve_speed_table(path: np.ndarray, spec: PriorSpec, ds_m: float = 1.0) -> np.ndarray:
    """Safe speed every ``ds_m`` metres along ``path``: sqrt(a_lat * R) capped at v_max, propagated
    backwards so a vehicle can slow down at CURVE_DECEL_MPS2 before reaching a curve."""
    total = arc_lengths(path)[-1]
    s = np.arange(0.0, total + ds_m, ds_m)
    hd = np.unwrap(headings_at_arc_lengths(path, np.minimum(s, total - 1e-6)))
    win = 3  # curvature over +-3 m smooths polyline kinks
    dh = np.abs(np.roll(hd, -win) - np.roll(hd, win))
    dh[:win] = np.abs(hd[2 * win] - hd[0])
    dh[-win:] = np.abs(hd[-1] - hd[-1 - 2 * win])
    curvature = dh / (2 * win * ds_m)
    vcap = np.minimum(spec.v_max_mps, np.sqrt(CURVE_LAT_ACCEL_MPS2 / np.maximum(curvature, 1e-9)))
    for i in range(len(vcap) - 2, -1, -1):
        vcap[i] = min(vcap[i], math.sqrt(vcap[i + 1] ** 2 + 2 * CURVE_DECEL_MPS2 * ds_m))
    return vcap


def speed_profiles(
    n: int,
    spec: PriorSpec,
    rng: np.random.Generator,
    *,
    speed_cap: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(speeds (n, H), travelled arc length (n, H), kind index (n,)) for n random profiles.

    ``speed_cap`` = (table (P, L) of safe speeds per metre, row index (n,), start arc length (n,)):
    the tracked target speed never exceeds the table at the current position (curves).
    """
    h = spec.horizon
    dt = spec.dt_s
    vmax = spec.v_max_mps
    kind = rng.choice(len(PROFILE_KINDS), size=n, p=np.array(PROFILE_WEIGHTS) / sum(PROFILE_WEIGHTS))
    t = np.arange(h) * dt
    v0 = rng.uniform(0.0, vmax, size=n)
    target = np.repeat(v0[:, None], h, axis=1)
    t1 = rng.uniform(0.0, 3.0, size=n)[:, None]
    t2 = t1 + rng.uniform(1.0, 3.5, size=n)[:, None]
    late = t >= t1
    for k, name in enumerate(PROFILE_KINDS):
        m = kind == k
        if not m.any():
            continue
        cnt = int(m.sum())
        if name == "cruise":
            v0[m] = rng.uniform(1.0, vmax, size=cnt)
            target[m] = v0[m][:, None]
        elif name == "brake_to_stop":
            v0[m] = rng.uniform(2.0, vmax, size=cnt)
            target[m] = np.where(late[m], 0.0, v0[m][:, None])
        elif name == "start_from_stop":
            v0[m] = np.where(rng.uniform(size=cnt) < 0.7, 0.0, rng.uniform(0.0, 2.0, size=cnt))
            vt = rng.uniform(4.0, vmax, size=cnt)[:, None]
            target[m] = np.where(late[m], vt, v0[m][:, None])
        elif name == "slow_and_go":
            v0[m] = rng.uniform(4.0, vmax, size=cnt)
            vlow = v0[m][:, None] * rng.uniform(0.0, 0.7, size=cnt)[:, None]
            vhigh = rng.uniform(0.5, 1.0, size=cnt)[:, None] * vmax
            target[m] = np.where(t >= t2[m], vhigh, np.where(late[m], vlow, v0[m][:, None]))
        elif name == "follow":
            n_sw = 4
            sw_t = np.sort(rng.uniform(0.0, h * dt, size=(cnt, n_sw)), axis=1)
            sw_v = rng.uniform(0.0, vmax, size=(cnt, n_sw))
            seg = (t[None, :, None] >= sw_t[:, None, :]).sum(axis=2)  # (cnt, H) 0..n_sw
            vals = np.concatenate([v0[m][:, None], sw_v], axis=1)
            target[m] = np.take_along_axis(vals, seg, axis=1)
        elif name == "standing":
            v0[m] = 0.0
            target[m] = 0.0
    gain = rng.uniform(0.6, 2.0, size=n)
    amax = rng.uniform(1.0, spec.accel_max_mps2, size=n)
    dmax = rng.uniform(1.5, spec.decel_max_mps2, size=n)
    tau = 0.3
    v = np.empty((n, h))
    s = np.empty((n, h))
    if speed_cap is not None:
        table, rows, s_start = speed_cap
        lat_scale = np.sqrt(rng.uniform(0.8, 1.4, size=n))
        v0 = np.minimum(v0, table[rows, np.clip(s_start.astype(int), 0, table.shape[1] - 1)] * lat_scale)
    v[:, 0] = v0
    s[:, 0] = 0.0
    a = np.zeros(n)
    for i in range(1, h):
        tgt = target[:, i - 1]
        if speed_cap is not None:
            col = np.clip((s_start + s[:, i - 1]).astype(int) + 1, 0, table.shape[1] - 1)
            tgt = np.minimum(tgt, table[rows, col] * lat_scale)
        a_cmd = np.clip(gain * (tgt - v[:, i - 1]), -dmax, amax)
        a = a + (a_cmd - a) * (dt / tau)
        v_new = np.clip(v[:, i - 1] + a * dt, 0.0, vmax)
        a = np.where(v_new <= 0.0, np.maximum(a, 0.0), a)
        v[:, i] = v_new
        s[:, i] = s[:, i - 1] + 0.5 * (v[:, i - 1] + v_new) * dt
    return v, s, kind


def generate_dataset(
    paths: Sequence[np.ndarray],
    n: int,
    spec: PriorSpec,
    seed: int,
    *,
    junction_arc_lengths_m: Sequence[float] | None = None,
    lateral_sigma_m: float = 0.15,
    heading_sigma_rad: float = math.radians(1.0),
) -> TrajectoryDataset:
    """``n`` samples over ``paths`` (world polylines). ``junction_arc_lengths_m[i]`` is where path i
    enters the junction (default: half its length); start points concentrate around it."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    if len(paths) == 0:
        raise ValueError("generate_dataset needs at least one reference path")
    rng = np.random.default_rng(seed)
    paths = [np.asarray(p, dtype=float) for p in paths]
    lengths = np.array([arc_lengths(p)[-1] for p in paths])
    junction = (
        np.asarray(junction_arc_lengths_m, dtype=float) if junction_arc_lengths_m is not None else lengths / 2
    )
    reach = spec.v_max_mps * spec.horizon * spec.dt_s + 1.0
    pidx = rng.integers(0, len(paths), size=n)
    near = rng.uniform(size=n) < 0.8
    s0_near = junction[pidx] + rng.uniform(-100.0, 30.0, size=n)
    s0_any = rng.uniform(0.0, 1.0, size=n) * (lengths[pidx] - reach)
    s0 = np.clip(np.where(near, s0_near, s0_any), 0.0, np.maximum(lengths[pidx] - reach, 0.0))
    tables = [curve_speed_table(p, spec) for p in paths]
    table = np.full((len(paths), max(len(t) for t in tables)), spec.v_max_mps)
    for i, tb in enumerate(tables):
        table[i, : len(tb)] = tb
    v, s_rel, kind = speed_profiles(n, spec, rng, speed_cap=(table, pidx, s0))
    lat0 = rng.normal(0.0, lateral_sigma_m, size=n)
    dhead = rng.normal(0.0, heading_sigma_rad, size=n)
    t = np.arange(spec.horizon) * spec.dt_s
    lat = lat0[:, None] * np.exp(-t / 0.8)[None]

    world = np.empty((n, spec.horizon, 2))
    ref_world = np.empty((n, spec.n_ref, 2))
    heading_path = np.empty(n)
    for i, path in enumerate(paths):
        m = pidx == i
        if not m.any():
            continue
        s_abs = s0[m][:, None] + s_rel[m]
        pts = points_at_arc_lengths(path, s_abs)
        hd = headings_at_arc_lengths(path, s_abs)
        normal = np.stack([-np.sin(hd), np.cos(hd)], axis=-1)
        world[m] = pts + lat[m][..., None] * normal
        heading_path[m] = hd[:, 0]
        ref_s = s0[m][:, None] + spec.ref_spacing_m * np.arange(spec.n_ref)
        ref_world[m] = points_at_arc_lengths(path, ref_s)
    origin = world[:, 0].copy()
    heading = heading_path + dhead
    local = to_local(world, origin, heading)
    ref_local = to_local(ref_world, origin, heading)
    cond = build_condition(v[:, 0], local[:, -1], ref_local, spec)
    return TrajectoryDataset(
        local_xy_m=local.astype(np.float32), cond=cond, world_xy_m=world, origin_xy_m=origin,
        heading_rad=heading, speeds_mps=v, path_index=pidx, kind_index=kind,
    )
