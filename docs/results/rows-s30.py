"""Session 30's DSIP rows with the default planner (``phase_starving_preempts`` false since session 29).

The runs (1000 s, seed 0, one at a time on the 2-core dev box with nothing else running: a DSIP
row's CBS gets what is left of each 0.35 s query deadline, so rows that run side by side plan
differently), for each setting L:D of the README's "Where DSIP stands" that had only an old-default
row, in this order: 6:HigD 8:HigD 6:MaxD 8:LowD 8:MinD 6:MedD 6:LowD (the other six, the 4-lane
settings and 6-lane MinD, were not reached in the session):

    dsip experiments --seeds 0 --layouts L --densities D --controllers dsip --duration 1000 \\
        --out runs/s30/exp-LD

Then, from the checkout's root:

    .venv/bin/python docs/results/rows-s30.py [RUNS_DIR]

prints the rows in the columns of docs/results/history.md, the planner's and SUMO's counts, and
each setting's README cell beside the old default's cell. The fixed-time figures are the 1000 s
seed-0 rows of docs/results/history.md (fixed_time_1000s.py; they do not depend on the planner).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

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


def load(runs: Path, layout: int, density: str) -> tuple[dict, dict] | None:
    """The metrics and planner report of one row, or None while it has not finished."""
    row_dir = runs / f"exp-{layout}{density}" / f"L{layout}-{density}-s0-dsip-1000s"
    if not (row_dir / "metrics.json").exists():
        return None
    metrics = json.loads((row_dir / "metrics.json").read_text())
    return metrics, metrics["planner"]


def cell(share: float, dtl: float, ddd: float, dtot: float, commit: str) -> str:
    text = f"{share:.0f} %, {dtl:.1f} / {ddd:.1f} / {dtot:.1f}"
    better = share > 100 and dtl < 0 and ddd < 0 and dtot < 0
    return f"{'**' + text + '**' if better else text} ({commit})"


def main(argv: list[str]) -> int:
    runs = Path(argv[1] if len(argv) > 1 else "runs/s30")
    found = []
    for layout in (4, 6, 8):
        for density in DENSITIES:
            got = load(runs, layout, density)
            if got is not None:
                found.append((layout, density, *got))
    print("| layout | density | controller | seed | mean time loss s | mean depart delay s | "
          "mean total delay s | mean speed m/s | throughput veh/h | gap violations | abrupt decel. | "
          "planner p50/p99 ms | fallbacks |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for layout, density, m, _ in found:
        lat = m["planner_latency_ms"]
        print(f"| {layout} | {density} | dsip | 0 | {m['mean_time_loss_s']:.2f} | "
              f"{m['mean_depart_delay_s']:.2f} | {m['mean_total_delay_s']:.2f} | {m['mean_speed_mps']:.2f} | "
              f"{m['throughput_veh_per_h']:.2f} | {m['gap_violations']} | {m['abrupt_decelerations']} | "
              f"{lat['p50']:.0f}/{lat['p99']:.0f} | {m['fallbacks']} |")
        tl, dd, tot, v, q = FIXED_TIME[(layout, density)]
        print(f"| {layout} | {density} | fixed-time | 0 | {tl:.2f} | {dd:.2f} | {tot:.2f} | {v:.2f} | "
              f"{q:.2f} | 0 | 0 | - | - |")
    print()
    print("| setting | min gap m | unresolved | SUMO collisions / EB warnings | queries past 0.4 s | "
          "deadline cuts | diffusion share | phase switches / preemptions | wall min |")
    print("|---|---|---|---|---|---|---|---|---|")
    for layout, density, m, p in found:
        print(f"| {layout} {density} | {m['min_gap_m']:.3f} | {p['unresolved_vehicles']} | "
              f"{m['sumo_collisions']} / {m['sumo_emergency_braking_warnings']} | {p['period_overruns']} | "
              f"{p['deadline_cut_queries']} of {p['planner_queries']} | {p['diffusion_share']:.2f} | "
              f"{p['phase_switches']} / {p['phase_preemptions']} | {m['wall_time_s'] / 60:.1f} |")
    print()
    print("| setting | new default's README cell | old default's cell |")
    print("|---|---|---|")
    for layout, density, m, _ in found:
        ft = FIXED_TIME[(layout, density)]
        dsip = tuple(m[k] for k in KEYS)
        results = json.loads((runs / f"exp-{layout}{density}" / "results.json").read_text())
        commit = results[0]["source_revision"]
        new = cell(100 * dsip[4] / ft[4], dsip[0] - ft[0], dsip[1] - ft[1], dsip[2] - ft[2], commit + "\\*")
        old = OLD_DEFAULT_CELLS.get((layout, density))
        print(f"| {layout} {density} | {new} | {old or '-'} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
