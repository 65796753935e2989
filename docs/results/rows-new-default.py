"""The DSIP rows of the default planner (``phase_starving_preempts`` false since session 29): the
15 seed-0 rows of the README's "Where DSIP stands" and the rows of later seeds.

The runs (1000 s, one at a time on the 2-core dev box with nothing else running: a DSIP row's
CBS gets what is left of each 0.35 s query deadline, so rows that run side by side plan
differently). Seed 0: 8-lane MaxD in session 28 and MedD in session 29 (with
``--planner-param phase_starving_preempts:=false``, before it was the default), then, for each
setting L:D, session 30 (runs/s30) in the order 6:HigD 8:HigD 6:MaxD 8:LowD 8:MinD 6:MedD 6:LowD
and session 31 (runs/s31) in the order 4:MaxD 4:HigD 4:MedD 4:LowD 4:MinD 6:MinD:

    dsip experiments --duration 1000 --seeds 0 --out runs/s28/exp-np --layouts 8 --densities MaxD \\
        --controllers dsip --planner-param phase_starving_preempts:=false     # s29: MedD
    dsip experiments --seeds 0 --layouts L --densities D --controllers dsip --duration 1000 \\
        --out runs/s3N/exp-LD

Later seeds, each with its own fixed-time row (L:D:seed): session 31 6:HigD:1 6:MedD:1, session
32 6:HigD:2 6:LowD:1 6:MaxD:1 8:MedD:1, session 33 8:MaxD:1 6:MinD:1 (at b6f62a5, whose new
setting is off by default), session 34 8:HigD:1 8:LowD:1 8:MinD:1 4:MaxD:1 4:HigD:1 4:MedD:1 (at
34a41ce, which differs from b6f62a5 in docs, tests and a docstring), session 35 4:MinD:1 4:LowD:1
6:HigD:3 6:MedD:2 6:HigD:4 (at dae5930, which plans as 34a41ce does):

    dsip experiments --duration 1000 --seeds S --layouts L --densities D --out runs/s3N/exp-LD-sS

and, after them, session 32's signal-only seed-0 rerun (fixed-time-rerun.py):

    dsip experiments --duration 1000 --seeds 0 --controllers fixed-time --out runs/s32/ft-s0

Then, from the checkout's root:

    .venv/bin/python docs/results/rows-new-default.py [RUNS_DIR ...]    # default: runs/s28 ... runs/s35

prints the rows in the columns of docs/results/history.md, the planner's and SUMO's counts, each
setting's README cell beside the old default's cell (the README's before session 30), the
depart delay both ways, and the README's grids of cells, one per seed, each with how many of its
settings are better than the signal on all four, and, for each setting with rows at more than
two seeds, its cells side by side. The depart delay both ways: over the departed
vehicles (the cells) and over every vehicle due by the end, those still waiting to enter
included, which is the same set of vehicles under both controllers. The fixed-time figures are
the row beside the DSIP row where the run has one, else one of the same setting and seed under
the given directories, else (seed 0) the 1000 s seed-0 rows of docs/results/history.md
(fixed_time_1000s.py; they do not depend on the planner). Rows are ordered by seed, then
setting; one found in more than one directory is printed once for each.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from statistics import fmean

from fixed_time_1000s import DENSITIES, FIXED_TIME, KEYS  # beside this script

# The README's cells of the old default (phase_starving_preempts true) before session 30, as it
# printed them: throughput as a share of the signal's, DSIP minus the signal in time loss / depart
# delay / total delay (s), the commit; bold where better on all four.
OLD_DEFAULT_CELLS = {
    (4, "MinD"): "**120 %, -42.8 / -49.1 / -47.0** (f9743ae)",
    (4, "LowD"): "**126 %, -44.3 / -85.6 / -46.1** (d405d84)",
    (4, "MedD"): "**126 %, -26.0 / -121.0 / -36.9** (ea74a95)",
    (4, "HigD"): "**128 %, -19.4 / -79.7 / -30.4** (6377bb9)",
    (4, "MaxD"): "**127 %, -17.3 / -61.1 / -23.0** (47a0452)",
    (6, "MinD"): "**115 %, -6.4 / -38.9 / -40.9** (eae66ee)",
    (6, "LowD"): "**112 %, -0.4 / -26.3 / -29.4** (eae66ee)",
    (6, "MedD"): "**114 %, -1.5 / -7.4 / -27.1** (364e78a)",
    (6, "HigD"): "**110 %, -0.0 / -6.6 / -22.6** (e9f02a4)",
    (6, "MaxD"): "**115 %, -8.0 / -9.2 / -26.2** (364e78a)",
    (8, "MinD"): "**118 %, -8.7 / -38.3 / -57.3** (ea74a95)",
    (8, "LowD"): "**111 %, -0.4 / -30.5 / -36.3** (e9f02a4)",
    (8, "HigD"): "**112 %, -4.0 / -37.0 / -28.4** (e9f02a4)",
}


def load(runs: Path, dirs: list[Path]) -> list[tuple]:
    """Every finished 1000 s DSIP row under runs/exp-*: (layout, density, seed, metrics, commit,
    the fixed-time figures it is compared with, the fixed-time gap violations and abrupt
    decelerations, the fixed-time metrics.json or None).

    The fixed-time row beside it when the run has one, else one of the same setting and seed
    anywhere under the given directories (session 32's signal-only rerun, runs/s32/ft-s0), else
    (seed 0 only) fixed_time_1000s.py's, whose rows had 0 gap violations and 0 abrupt
    decelerations (docs/results/history.md) and give no depart delay with the waiting vehicles.
    """
    rows = []
    for metrics_path in sorted(runs.glob("exp-*/L*-dsip-1000s/metrics.json")):
        layout_part, density, seed_part = metrics_path.parent.name.split("-")[:3]
        layout, seed = int(layout_part[1:]), int(seed_part[1:])
        metrics = json.loads(metrics_path.read_text())
        results = json.loads((metrics_path.parent.parent / "results.json").read_text())
        commit = next(r["source_revision"] for r in results if r["controller"] == "dsip")
        ft_path = fixed_time_path(metrics_path.parent.parent, dirs, layout, density, seed)
        if ft_path is not None:
            ft_metrics = json.loads(ft_path.read_text())
            fixed_time = tuple(round(ft_metrics[k], 2) for k in KEYS)
            ft_counts = (ft_metrics["gap_violations"], ft_metrics["abrupt_decelerations"])
        elif seed == 0:
            fixed_time, ft_counts, ft_metrics = FIXED_TIME[(layout, density)], (0, 0), None
        else:
            raise SystemExit(f"{metrics_path.parent}: no fixed-time row beside it for seed {seed}; "
                             f"run `dsip experiments` there with both controllers")
        rows.append((layout, density, seed, metrics, commit, fixed_time, ft_counts, ft_metrics))
    return rows


def fixed_time_path(run: Path, dirs: list[Path], layout: int, density: str, seed: int) -> Path | None:
    """The fixed-time metrics.json of this setting and seed: beside the DSIP row, else the first
    found under the given directories."""
    name = f"L{layout}-{density}-s{seed}-fixed-time-1000s/metrics.json"
    if (run / name).exists():
        return run / name
    return next((p for d in dirs for p in sorted(d.glob(f"*/{name}"))), None)


def cell(share: float, dtl: float, ddd: float, dtot: float, commit: str) -> str:
    text = f"{share:.0f} %, {dtl:+.1f} / {ddd:+.1f} / {dtot:+.1f}"
    better = share > 100 and dtl < 0 and ddd < 0 and dtot < 0
    return f"{'**' + text + '**' if better else text} ({commit})"


def differences(m: dict, ft: tuple) -> tuple[float, float, float, float]:
    """A DSIP row against the fixed-time figures ``ft`` (KEYS' order): throughput as a share of
    the signal's (%), then DSIP minus the signal in time loss, depart delay and total delay (s)."""
    dsip = tuple(m[k] for k in KEYS)
    return 100 * dsip[4] / ft[4], dsip[0] - ft[0], dsip[1] - ft[1], dsip[2] - ft[2]


def readme_cell(diffs: tuple[float, float, float, float], commit: str) -> str:
    """A DSIP row's README cell from its ``differences`` against the signal."""
    return cell(*diffs, commit + "\\*")


def main(argv: list[str]) -> int:
    dirs = [Path(a) for a in argv[1:]] or [Path(f"runs/s{n}") for n in range(28, 36)]
    settings = [(layout, density) for layout in (4, 6, 8) for density in DENSITIES]
    order = {key: i for i, key in enumerate(settings)}
    found = sorted((row for runs in dirs for row in load(runs, dirs)), key=lambda r: (r[2], order[r[:2]]))
    print("| layout | density | controller | seed | mean time loss s | mean depart delay s | "
          "mean total delay s | mean speed m/s | throughput veh/h | gap violations | abrupt decel. | "
          "planner p50/p99 ms | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for layout, density, seed, m, _, (tl, dd, tot, v, q), (ft_gaps, ft_abrupt), _ in found:
        lat = m["planner_latency_ms"]
        print(f"| {layout} | {density} | dsip | {seed} | {m['mean_time_loss_s']:.2f} | "
              f"{m['mean_depart_delay_s']:.2f} | {m['mean_total_delay_s']:.2f} | {m['mean_speed_mps']:.2f} | "
              f"{m['throughput_veh_per_h']:.2f} | {m['gap_violations']} | {m['abrupt_decelerations']} | "
              f"{lat['p50']:.0f}/{lat['p99']:.0f} | {m['fallbacks']} |")
        print(f"| {layout} | {density} | fixed-time | {seed} | {tl:.2f} | {dd:.2f} | {tot:.2f} | {v:.2f} | "
              f"{q:.2f} | {ft_gaps} | {ft_abrupt} | - | - |")
    print()
    print("| setting | min gap m | unresolved | SUMO collisions / EB warnings | queries past 0.4 s | "
          "deadline cuts | diffusion share | phase switches / preemptions | wall min |")
    print("|---|---|---|---|---|---|---|---|---|")
    for layout, density, seed, m, _, _, _, _ in found:
        p = m["planner"]
        print(f"| {setting(layout, density, seed)} | {m['min_gap_m']:.3f} | {p['unresolved_vehicles']} | "
              f"{m['sumo_collisions']} / {m['sumo_emergency_braking_warnings']} | {p['period_overruns']} | "
              f"{p['deadline_cut_queries']} of {p['planner_queries']} | {p['diffusion_share']:.2f} | "
              f"{p['phase_switches']} / {p.get('phase_preemptions', '-')} | {m['wall_time_s'] / 60:.1f} |")
    print()
    print("| setting | new default's README cell | old default's cell |")
    print("|---|---|---|")
    for layout, density, seed, m, commit, ft, _, _ in found:
        new = readme_cell(differences(m, ft), commit)
        old = OLD_DEFAULT_CELLS.get((layout, density)) if seed == 0 else None
        print(f"| {setting(layout, density, seed)} | {new} | {old or '-'} |")
    print()
    # The depart delay over the same vehicles for both controllers: every vehicle due by the end
    # (planned departure passed), those still waiting to enter with their delay so far. The
    # mean over departed vehicles only (the cells above) averages over more vehicles for the
    # controller that inserts more, and the later ones inserted wait longer.
    print("| setting | due vehicles | departed DSIP / signal | depart delay, departed only: DSIP / signal / "
          "difference s | incl. waiting: DSIP / signal / difference s |")
    print("|---|---|---|---|---|")
    for layout, density, seed, m, _, ft, _, ft_m in found:
        due = m["vehicles_departed"] + m["vehicles_waiting_to_enter"]
        only = f"{m['mean_depart_delay_s']:.2f} / {ft[1]:.2f} / {m['mean_depart_delay_s'] - ft[1]:+.1f}"
        if ft_m is None:
            print(f"| {setting(layout, density, seed)} | {due} | {m['vehicles_departed']} / - | {only} | "
                  f"{m['mean_depart_delay_incl_waiting_s']:.2f} / - / - |")
            continue
        ft_due = ft_m["vehicles_departed"] + ft_m["vehicles_waiting_to_enter"]
        if ft_due != due:
            raise SystemExit(f"{setting(layout, density, seed)}: {due} vehicles due under DSIP, {ft_due} "
                             f"under the signal; the two rows do not share their routes")
        dsip_w, ft_w = m["mean_depart_delay_incl_waiting_s"], ft_m["mean_depart_delay_incl_waiting_s"]
        print(f"| {setting(layout, density, seed)} | {due} | {m['vehicles_departed']} / "
              f"{ft_m['vehicles_departed']} | {only} | {dsip_w:.2f} / {ft_w:.2f} / {dsip_w - ft_w:+.1f} |")
    # the last row found where a setting and seed have more than one
    latest = {(layout, density, seed): (differences(m, ft), commit)
              for layout, density, seed, m, commit, ft, _, _ in found}
    print_seed_grids(latest)
    print_settings_over_seeds(latest)
    return 0


Latest = dict[tuple[int, str, int], tuple[tuple[float, float, float, float], str]]


def readme_cells(latest: Latest) -> dict[tuple[int, str, int], str]:
    """(layout, density, seed) -> the README cell of that row."""
    return {key: readme_cell(diffs, commit) for key, (diffs, commit) in latest.items()}


def print_seed_grids(latest: Latest) -> None:
    """One layout x density grid of README cells per seed, '-' where that seed has no row;
    ``latest``: (layout, density, seed) -> (``differences``, commit) of one row each."""
    cells = readme_cells(latest)
    for seed in sorted({key[2] for key in cells}):
        print()
        print(f"seed {seed}:")
        print()
        print("| layout | " + " | ".join(DENSITIES) + " |")
        print("|---|" + "---|" * len(DENSITIES))
        for layout in (4, 6, 8):
            row = (cells.get((layout, density, seed), "-") for density in DENSITIES)
            print(f"| {layout} | " + " | ".join(row) + " |")
        keys = [key for key in cells if key[2] == seed]
        behind = [f"{key[0]} {key[1]}" for key in keys if not cells[key].startswith("**")]   # bold: better
        print()
        print(f"seed {seed}: better than the signal on all four in {len(keys) - len(behind)} of {len(keys)} "
              f"settings" + (f"; not at {', '.join(behind)}" if behind else ""))


def print_settings_over_seeds(latest: Latest) -> None:
    """Every setting with rows at more than two seeds: its README cell at each seed, side by side
    ('-' where that seed has no row), at how many of its seeds DSIP is better than the signal on
    all four, and the mean of the four figures over its seeds (``latest`` as for
    ``print_seed_grids``)."""
    cells = readme_cells(latest)
    seeds = sorted({key[2] for key in cells})
    wide = [key for key in dict.fromkeys(key[:2] for key in cells)
            if sum(1 for s in seeds if (*key, s) in cells) > 2]
    if not wide:
        return
    print()
    print("| setting | " + " | ".join(f"seed {s}" for s in seeds)
          + " | better on all four | mean over its seeds |")
    print("|---|" + "---|" * (len(seeds) + 2))
    for layout, density in wide:
        row = [cells.get((layout, density, s), "-") for s in seeds]
        ran = [c for c in row if c != "-"]
        better = sum(1 for c in ran if c.startswith("**"))   # bold: better on all four
        own = [diffs for key, (diffs, _) in latest.items() if key[:2] == (layout, density)]
        share, dtl, ddd, dtot = (fmean(column) for column in zip(*own, strict=True))
        print(f"| {layout} {density} | " + " | ".join(row) + f" | {better} of {len(ran)} seeds | "
              f"{share:.0f} %, {dtl:+.1f} / {ddd:+.1f} / {dtot:+.1f} |")


def setting(layout: int, density: str, seed: int) -> str:
    return f"{layout} {density}" + (f" seed {seed}" if seed else "")


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
