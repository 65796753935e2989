"""The prior benchmark behind ``dsip bench prior``: quality on held-out queries and CPU latency.

Quality sets (``n`` queries each, seeds disjoint from training seed 0):

- ``train_layouts``: held-out start/goal pairs (seed 1001) on the training layouts;
- ``heldout_layout``: the synthetic layout never used in training (5 lanes/direction, 3.6 m lanes,
  rotated 0.5 rad, 120 m approaches; seed 1002);
- ``heldout_layout_disks``: the same queries, each with one collision disk next to its path
  (``evaluate.with_disks``);
- ``sumo_layout_<L>``: movements of the generated SUMO net ``--layout L`` (needs sim_bridge/SUMO;
  skipped with a note when unavailable).

Each of ``learned`` (the learned prior + guidance) and ``guidance_only`` (lambda_p = 0: no network,
gradient descent of eq. 12 from the same noise; see ``planner_node.sampling``) reports the metrics
of ``heldout_layout`` at top level (``disk_violations`` from ``heldout_layout_disks``), the per-set
metrics under ``sets`` and ``latency_ms[B] = {"from_noise_p50", "warm_p50"}``: the median wall time
of one whole ``sample()`` call for B vehicles (validation, preparation, denoising, guidance), warm =
re-noise the previous plan shifted by 4 steps (0.4 s) and denoise ``warm_steps`` steps.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import replace

import numpy as np
import torch

from planner_node.prior.checkpoint import Prior
from planner_node.prior.evaluate import eval_queries, trajectory_metrics, with_disks
from planner_node.prior.layouts import heldout_paths, sumo_paths, training_paths
from planner_node.sampling import SamplerConfig, TrajectorySampler, VehicleQuery

BATCH_SIZES = (1, 8, 64, 128, 256, 350, 512)
WARM_SHIFT_STEPS = 4


def _warm(queries: list[VehicleQuery], reference: np.ndarray, shift: int) -> list[VehicleQuery]:
    """Queries whose start is ``shift`` steps along the reference, warm-started from it (shifted)."""
    out = []
    for q, ref in zip(queries, reference, strict=True):
        vel = ref[-1] - ref[-2]
        tail = ref[-1] + vel * np.arange(1, shift + 1)[:, None]
        warm = np.concatenate([ref[shift:], tail])
        d = ref[shift + 1] - ref[shift]
        heading = float(np.arctan2(d[1], d[0])) if np.linalg.norm(d) > 0.05 else q.heading_rad
        out.append(VehicleQuery(q.vehicle_id, (float(warm[0, 0]), float(warm[0, 1])), heading,
                                float(np.linalg.norm(d) / 0.1), (float(warm[-1, 0]), float(warm[-1, 1])),
                                q.reference_path_xy_m, (), warm))
    return out


def _latency(sampler: TrajectorySampler, queries, batch_sizes, repeats: int) -> dict:
    out = {}
    for b in batch_sizes:
        reps = max(3, repeats if b <= 128 else repeats // 2)
        sub = (queries * (b // len(queries) + 1))[:b]
        for _ in range(3):  # warm-up: the first calls of a new batch size pay for allocations
            sampler.sample(sub)
        ts = []
        for _ in range(reps):
            t0 = time.perf_counter()
            sampler.sample(sub)
            ts.append(time.perf_counter() - t0)
        out[b] = statistics.median(ts) * 1000.0
    return out


def _round(d: dict) -> dict:
    return {k: (round(v, 4) if isinstance(v, float) else v) for k, v in d.items()}


def run_benchmark(
    prior: Prior,
    *,
    n: int = 256,
    batch_sizes=BATCH_SIZES,
    repeats: int = 10,
    sumo_layouts=(8,),
    config: SamplerConfig | None = None,
    threads: int = 2,
    log=print,
) -> dict:
    torch.set_num_threads(threads)
    base = config or SamplerConfig()
    configs = {"learned": base, "guidance_only": replace(base, use_prior=False)}
    sets: dict[str, tuple[list[VehicleQuery], np.ndarray]] = {}
    p, j, _ = training_paths()
    sets["train_layouts"] = eval_queries(p, j, n, 1001, prior.spec)
    p, j, _ = heldout_paths()
    q, ref = eval_queries(p, j, n, 1002, prior.spec)
    sets["heldout_layout"] = (q, ref)
    sets["heldout_layout_disks"] = (with_disks(q, ref, 7), ref)
    notes = []
    for layout in sumo_layouts:
        try:
            p, j, _ = sumo_paths(layout)
        except Exception as exc:  # SUMO/sim_bridge missing: report, do not fail the benchmark
            notes.append(f"sumo layout {layout} skipped: {exc.__class__.__name__}: {exc}")
            continue
        sets[f"sumo_layout_{layout}"] = eval_queries(p, j, n, 1003 + layout, prior.spec)
    result: dict = {
        "checkpoint": str(prior.path) if prior.path else None,
        "sampler": {k: v for k, v in base.__dict__.items() if k != "weights"}
        | {"weights": dict(base.weights.__dict__)},
        "threads": threads,
        "notes": notes,
    }
    ref_metrics = {name: _round(trajectory_metrics(r, qs, prior.spec)) for name, (qs, r) in sets.items()}
    result["reference_trajectories"] = ref_metrics
    lat_queries, lat_ref = sets["heldout_layout"]
    warm_queries = _warm(lat_queries, lat_ref, WARM_SHIFT_STEPS)
    for name, cfg in configs.items():
        sampler = TrajectorySampler(prior, cfg)
        per_set = {}
        for set_name, (qs, _ref) in sets.items():
            res = sampler.sample(qs)
            per_set[set_name] = _round(trajectory_metrics(res.best_xy_m, qs, prior.spec))
            log(f"{name:14s} {set_name:22s} " + " ".join(
                f"{k}={per_set[set_name][k]}" for k in
                ("goal_error_m", "lane_deviation_mean_m", "lane_deviation_max_m", "max_accel_mps2",
                 "speed_limit_violations", "disk_violations")))
        warm_res = sampler.sample(warm_queries)
        per_set["heldout_layout_warm"] = _round(
            trajectory_metrics(warm_res.best_xy_m, warm_queries, prior.spec)
        )
        cold = _latency(sampler, lat_queries, batch_sizes, repeats)
        warm = _latency(sampler, warm_queries, batch_sizes, repeats)
        top = dict(per_set["heldout_layout"])
        top["disk_violations"] = per_set["heldout_layout_disks"]["disk_violations"]
        top["latency_ms"] = {
            str(b): {"from_noise_p50": round(cold[b], 2), "warm_p50": round(warm[b], 2)} for b in batch_sizes
        }
        top["sets"] = per_set
        result[name] = top
        log(f"{name:14s} latency ms " + " ".join(
            f"B{b}:{cold[b]:.1f}/{warm[b]:.1f}" for b in batch_sizes) + "  (from noise / warm)")
    return result
