"""Quality and speed of the profile prior: ``python -m planner_node.sampling.bench --json``.

Quality, on held-out queries of the training generator (seeds disjoint from training seed 0):

- ``heldout`` (seed 1001): the conditioning of ``n`` fresh profiles as queries; share of raw samples
  ``valid_raw``, window error p50/p95 at t_w (position m, speed m/s), share of samples faster than
  the curve cap + 0.3 m/s inside the curve, with S = 1 and the best of S = 8, and with S = 1
  without the clamp of x0 to the data range (``clamp_x0=False``);
- ``boxes`` (seed 2002): moving profiles (cruise/accelerate/general, >= 3 m/s at the box start),
  their window at 6.3 s, and one forbidden box they run through (t0 in [0.8, 2.5] s, 0.7-1.5 s long)
  that a comfortable brake (2.5 m/s^2 cosine ramp) could still avoid; share of samples in the box
  and valid, with and without guidance.

Speed: the median wall time of one ``sample()`` call (validation, denoising, decoding, flags) over
``repeats`` calls after 3 warm-up calls, B queries x S = 1 sample, ``torch.set_num_threads(threads)``
(``latency_ms``; ``latency_ms_with_boxes``: every query with one box), with the median CPU time of
the process per call beside it (``cpu_ms``) and the 1-minute load average before and after: on a
machine shared with other work the wall time grows with the load, the CPU time much less.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from dataclasses import asdict, replace

import numpy as np
import torch

from planner_node.sampling.checkpoint import ProfilePrior, load_default_profile_prior, load_profile_prior
from planner_node.sampling.data import KINDS, _Analytic, _ramp_duration, generate_profiles
from planner_node.sampling.representation import CURVE_FAR_M, ProfileSpec
from planner_node.sampling.sampler import (
    Box,
    CurveCap,
    ProfileQuery,
    ProfileSampler,
    ProfileSamplerConfig,
    ProfileSamples,
    Window,
    free_flow_window,
)

BATCH_SIZES = (1, 64, 256, 512)


def queries_from_data(data, t_w: np.ndarray | None = None) -> list[ProfileQuery]:
    out = []
    for i in range(len(data)):
        curve = None if data.s_c0[i] >= CURVE_FAR_M else CurveCap(float(data.s_c0[i]), float(data.s_c1[i]),
                                                                   float(data.v_c[i]))
        out.append(ProfileQuery(float(data.v0[i]), float(data.a0[i]),
                                Window(float(data.t_w[i]), float(data.s_w[i]), float(data.v_w[i])),
                                float(data.v_max[i]), curve))
    return out


def heldout_queries(n: int, seed: int = 1001, spec: ProfileSpec | None = None):
    data = generate_profiles(n, seed, spec)
    return queries_from_data(data), data


def box_queries(n: int, seed: int = 2002, spec: ProfileSpec | None = None) -> list[ProfileQuery]:
    """Moving vehicles that would run through a box a comfortable brake avoids (see the docstring)."""
    spec = spec or ProfileSpec()
    rng = np.random.default_rng(seed)
    out: list[ProfileQuery] = []
    while len(out) < n:
        data = generate_profiles(4 * n, int(rng.integers(1 << 30)), spec)
        dec = spec.basis.decode(data.ctrl)
        m = len(data)
        t0 = rng.uniform(0.8, 2.5, m)
        t1 = np.minimum(t0 + rng.uniform(0.7, 1.5, m), spec.t_end_s)
        rows0, rows1 = spec.basis.at(t0)[0], spec.basis.at(t1)[0]
        rv0 = spec.basis.at(t0)[1]
        p0 = (data.ctrl * rows0).sum(1)
        p1 = (data.ctrl * rows1).sum(1)
        dv = -data.v0[:, None]
        brake = _Analytic(data.v0.copy(), np.zeros((m, 1)),
                          _ramp_duration(dv, np.full((m, 1), 2.5), np.full((m, 1), 4.0)), dv)
        s_brake = np.array([brake.s(np.array([t]))[i, 0] for i, t in enumerate(t1)])
        s_lo = s_brake + rng.uniform(1.0, 4.0, m) + 0.5
        s_hi = np.maximum(p0, s_lo) + rng.uniform(3.0, 8.0, m)
        moving = np.isin(data.kind, [KINDS.index(k) for k in ("cruise", "accelerate", "general")])
        ok = moving & ((data.ctrl * rv0).sum(1) >= 3.0) & (p1 > s_lo + 1.0)
        for i in np.nonzero(ok)[0]:
            if len(out) >= n:
                break
            w = Window(spec.t_end_s, float(dec["s_m"][i, -1]), float(dec["v_mps"][i, -1]))
            out.append(ProfileQuery(float(data.v0[i]), float(data.a0[i]), w, float(data.v_max[i]), None,
                                    (Box(float(t0[i]), float(t1[i]), float(s_lo[i]), float(s_hi[i])),)))
    return out


def _pct(x: np.ndarray, q: float) -> float:
    return round(float(np.percentile(x, q)), 4)


def quality(samples: ProfileSamples, queries: list[ProfileQuery], spec: ProfileSpec) -> dict:
    err = samples.window_error
    cap_viol = np.zeros(samples.valid_raw.shape, dtype=bool)
    for i, q in enumerate(queries):
        if q.curve is not None:
            s0, s1, vc = q.curve
            inside = (samples.s_m[i] >= s0) & (samples.s_m[i] <= s1)
            cap_viol[i] = (inside & (samples.v_mps[i] > vc + 0.3)).any(-1)
    best = np.arange(len(samples.best)), samples.best
    return {
        "valid_raw_share": round(float(samples.valid_raw.mean()), 4),
        "window_pos_err_m_p50": _pct(err[..., 0], 50),
        "window_pos_err_m_p95": _pct(err[..., 0], 95),
        "window_speed_err_mps_p50": _pct(err[..., 1], 50),
        "window_speed_err_mps_p95": _pct(err[..., 1], 95),
        "curve_cap_exceeded_share": round(float(cap_viol.mean()), 4),
        "best_window_pos_err_m_p95": _pct(err[best][..., 0], 95),
        "best_window_speed_err_mps_p95": _pct(err[best][..., 1], 95),
        "best_valid_share": round(float(samples.valid_raw[best].mean()), 4),
    }


def latency_ms(sampler: ProfileSampler, queries: list[ProfileQuery], batch_sizes, repeats: int,
               cpu: dict | None = None) -> dict:
    """Median wall time per call (ms) per batch size; ``cpu`` (if given) gets the median CPU time of
    this process per call, which a machine shared with other work does not inflate as much."""
    out = {}
    for b in batch_sizes:
        sub = (queries * (b // len(queries) + 1))[:b]
        for _ in range(3):
            sampler.sample(sub)
        ts, cs = [], []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            sampler.sample(sub)
            ts.append(time.perf_counter() - t0)
            cs.append(time.process_time() - c0)
        out[str(b)] = round(statistics.median(ts) * 1000.0, 2)
        if cpu is not None:
            cpu[str(b)] = round(statistics.median(cs) * 1000.0, 2)
    return out


def run_benchmark(prior: ProfilePrior, config: ProfileSamplerConfig | None = None, *, n: int = 1024,
                  n_boxes: int = 256, repeats: int = 10, batch_sizes=BATCH_SIZES, threads: int = 1) -> dict:
    torch.set_num_threads(threads)
    config = config or ProfileSamplerConfig()
    spec = prior.spec
    queries, _ = heldout_queries(n, 1001, spec)
    one = ProfileSampler(prior, replace(config, samples_per_query=1))
    eight = ProfileSampler(prior, replace(config, samples_per_query=8))
    result = {
        "machine": f"{platform.machine()} {platform.processor() or ''}".strip(),
        "cpus": os.cpu_count(),
        "torch": torch.__version__,
        "threads": threads,
        "checkpoint": str(prior.path) if prior.path else None,
        "sampler": asdict(config),
        "heldout": {"n": n, "S1": quality(one.sample(queries), queries, spec),
                    "S8": quality(eight.sample(queries), queries, spec),
                    "S1_no_clamp": quality(ProfileSampler(prior, replace(config, samples_per_query=1,
                                                                         clamp_x0=False)).sample(queries),
                                           queries, spec)},
    }
    bq = box_queries(n_boxes, 2002, spec)
    guided = one.sample(bq)
    plain = ProfileSampler(prior, replace(config, samples_per_query=1, guide_last_steps=0)).sample(bq)
    guided8 = eight.sample(bq)
    result["boxes"] = {
        "n": n_boxes,
        "in_box_share_unguided": round(float(plain.box_violation.mean()), 4),
        "in_box_share_guided": round(float(guided.box_violation.mean()), 4),
        "valid_raw_share_guided": round(float(guided.valid_raw.mean()), 4),
        "best_of_8_in_box_or_invalid_share": round(float(
            (guided8.box_violation | ~guided8.valid_raw)[np.arange(n_boxes), guided8.best].mean()), 4),
    }
    result["load_average_1min"] = round(os.getloadavg()[0], 2)
    cpu, cpu_boxes = {}, {}
    result["latency_ms"] = latency_ms(one, queries, batch_sizes, repeats, cpu)
    result["latency_ms_with_boxes"] = latency_ms(one, bq, (512,), repeats, cpu_boxes)
    result["cpu_ms"] = cpu
    result["cpu_ms_with_boxes"] = cpu_boxes
    result["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    return result


def figure(prior: ProfilePrior, path, config: ProfileSamplerConfig | None = None, samples: int = 8):
    """A PNG of raw samples (s and v over t) for five typical queries, the window as a dot."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    config = replace(config or ProfileSamplerConfig(), samples_per_query=samples)
    cases = [
        ("free flow from rest", ProfileQuery(0.0, 0.0, free_flow_window(0.0))),
        ("slow down for a later window", ProfileQuery(13.0, 0.0, Window(5.0, 45.0, 9.0))),
        ("stop at 30 m and wait", ProfileQuery(11.0, 0.0, Window(6.3, 30.0, 0.0))),
        ("curve cap 6 m/s at 35-55 m", ProfileQuery(12.0, 0.0, Window(6.3, 48.0, 6.0), 13.89,
                                                    CurveCap(35.0, 55.0, 6.0))),
        ("yield to a box at 1-2.5 s", ProfileQuery(10.0, 0.0, Window(6.3, 63.0, 10.0),
                                                   boxes=(Box(1.0, 2.5, 20.0, 30.0),))),
    ]
    res = ProfileSampler(prior, config).sample([q for _, q in cases])
    fig, axes = plt.subplots(2, len(cases), figsize=(3.2 * len(cases), 5.5), dpi=90, sharex=True)
    for i, (title, q) in enumerate(cases):
        for j in range(samples):
            axes[0, i].plot(res.t_s, res.s_m[i, j], lw=0.8)
            axes[1, i].plot(res.t_s, res.v_mps[i, j], lw=0.8)
        axes[0, i].plot([q.window[0]], [q.window[1]], "ko", ms=4)
        axes[1, i].plot([q.window[0]], [q.window[2]], "ko", ms=4)
        for box in q.boxes:
            axes[0, i].add_patch(plt.Rectangle((box[0], box[2]), box[1] - box[0], box[3] - box[2],
                                               color="r", alpha=0.25))
        if q.curve is not None:
            axes[0, i].axhspan(q.curve[0], q.curve[1], color="orange", alpha=0.15)
            axes[1, i].axhline(q.curve[2], color="orange", ls="--", lw=0.8)
        axes[0, i].set_title(title, fontsize=9)
        axes[1, i].set_xlabel("t [s]")
    axes[0, 0].set_ylabel("s [m]")
    axes[1, 0].set_ylabel("v [m/s]")
    fig.suptitle(f"raw samples ({samples} per query, {config.scheduler} {config.num_steps} steps); "
                 f"valid {res.valid_raw.mean():.2f}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The benchmark's options (``main``'s and ``dsip bench prior``'s)."""
    p.add_argument("--checkpoint", default=None,
                   help="default: the shipped planner_node/models/profile_prior.pt")
    p.add_argument("--n", type=int, default=1024, help="held-out queries")
    p.add_argument("--n-boxes", type=int, default=256)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=None, help="denoising steps (default: the sampler's)")
    p.add_argument("--scheduler", choices=("ddim", "ddpm"), default=None)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--figure", default=None, help="also write a PNG of raw samples for typical queries")


def run(args: argparse.Namespace) -> int:
    """Run the benchmark with the options of ``add_arguments`` and print its result."""
    prior = load_profile_prior(args.checkpoint) if args.checkpoint else load_default_profile_prior()
    config = ProfileSamplerConfig()
    if args.steps is not None:
        config = replace(config, num_steps=args.steps)
    if args.scheduler is not None:
        config = replace(config, scheduler=args.scheduler)
    if args.figure:
        figure(prior, args.figure, config)
    result = run_benchmark(prior, config, n=args.n, n_boxes=args.n_boxes, repeats=args.repeats,
                           threads=args.threads)
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        for key, value in result.items():
            print(f"{key}: {value}")
    return 0


def main(argv: list[str] | None = None, prog: str = "python -m planner_node.sampling.bench") -> int:
    p = argparse.ArgumentParser(prog=prog, description=__doc__.split("\n")[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
