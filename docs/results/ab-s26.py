"""Session 26's speed-only changes timed against the code they replaced, in one process, on the
inputs of real planning queries (docs/planner.md, "Measured figures of session 26").

    .venv/bin/python docs/results/ab-s26.py runs/rec-8MaxD-s1/bag [--queries 12] [--repeats 9]

The bag: ``dsip run --layout 8 --density MaxD --controller dsip --seed 1 --duration 230 --record
--out runs/rec-8MaxD-s1``. The planner (without CBS) plans the bag's states after 200 s while the
inputs of the three changed functions are captured; then the old code (written out here) and
the new one run on those inputs, alternated, and the medians are printed in ms per query.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from dsip_ros.commands.bench_planner import bag_traffic
from planner_node import fallback, guide_kernel, kernels, sampling, yielding
from planner_node.config import PlannerConfig
from planner_node.node import build_low_level
from planner_node.query import Planner


def capture(bag: Path, queries: int) -> tuple[dict[str, list], int]:
    """Plan ``queries`` planning steps of the bag, keeping the changed functions' inputs."""
    cap: dict[str, list] = {"d2": [], "frames": [], "headings": []}
    distances, resolve, unwrap = sampling.vertex_distances, fallback.resolve, kernels.unwrap_rows

    def vertex_distances(x, lane):
        out = distances(x, lane)
        cap["d2"].append(out.clone())
        return out

    def resolve_kept(candidates, candidate_ok, paths, *args, **kwargs):
        cap["frames"].append((candidates.copy(), [np.array(p) for p in kwargs["ref_paths"]]))
        return resolve(candidates, candidate_ok, paths, *args, **kwargs)

    def unwrap_kept(p):
        cap["headings"].append(p.copy())
        return unwrap(p)

    sampling.vertex_distances = vertex_distances
    fallback.resolve, kernels.unwrap_rows = resolve_kept, unwrap_kept
    try:
        cfg = PlannerConfig.from_params({"use_cbs": False})
        planner = Planner(cfg, build_low_level(cfg))
        imap, snaps, _ = bag_traffic(bag, every=cfg.plan_every_steps, warmup_s=200.0, queries=queries)
        planner.set_map(imap)
        for snap in snaps:
            planner.plan(snap)
    finally:
        sampling.vertex_distances, fallback.resolve, kernels.unwrap_rows = distances, resolve, unwrap
    return cap, len(snaps)


def pairs(cap: dict[str, list]):
    """(name, old, new) of each change, as functions over all captured inputs."""
    def old_argmin():
        for d in cap["d2"]:
            np.ascontiguousarray(d.argmin(dim=2).numpy(), dtype=np.int64)

    def new_argmin():
        for d in cap["d2"]:
            guide_kernel.argmin_last(np.ascontiguousarray(d.numpy()))

    def old_frames():           # resolve's frames one vehicle at a time, and each sample's end
        for cands, refs in cap["frames"]:
            start = cands[:, 0]
            for v, path in enumerate(refs):
                path = np.asarray(path, dtype=float)
                cum = yielding.arc_lengths(path)
                if not np.array_equal(path[0], start[v]):
                    yielding.project(path, cum, start[v][None])
                yielding.project(path, cum, cands[v, -1][None])

    def new_frames():
        for cands, refs in cap["frames"]:
            paths = kernels.f64(np.stack([np.asarray(p, dtype=float) for p in refs]))
            cums, _ = kernels.path_frames(paths, kernels.f64(cands[:, 0]))
            kernels.end_arcs(paths, cums, np.arange(len(refs), dtype=np.int64), kernels.f64(cands[:, -1]))

    def old_unwrap():
        for h in cap["headings"]:
            np.unwrap(h, axis=-1)

    def new_unwrap():
        for h in cap["headings"]:
            kernels.unwrap_rows(np.ascontiguousarray(h))

    return (("nearest-lane-point argmin", old_argmin, new_argmin),
            ("path frames and end arcs", old_frames, new_frames),
            ("heading unwrap", old_unwrap, new_unwrap))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("bag", type=Path)
    parser.add_argument("--queries", type=int, default=12)
    parser.add_argument("--repeats", type=int, default=9)
    args = parser.parse_args()
    torch.set_num_threads(1)
    cap, n = capture(args.bag, args.queries)
    for name, old, new in pairs(cap):
        times: dict[str, list[float]] = {"old": [], "new": []}
        for rep in range(args.repeats):
            order = (("old", old), ("new", new)) if rep % 2 == 0 else (("new", new), ("old", old))
            for label, fn in order:
                t0 = time.perf_counter()
                fn()
                times[label].append((time.perf_counter() - t0) * 1e3 / n)
        print(f"{name:28s} old {statistics.median(times['old']):6.2f} ms/query  "
              f"new {statistics.median(times['new']):6.2f} ms/query")
    print(f"{n} queries, {len(cap['d2']) / n:.2f} argmin calls and {len(cap['frames'][0][1])} vehicles "
          "in the first walk")


if __name__ == "__main__":
    main()
