"""Session 29's closed loops without CBS at every layout and density, beside the fixed-time rows.

The runs (1000 s, seed 0; two side by side on the 2-core dev box: they plan the same whatever the
machine's speed), for each layout L in 4 6 8 and density D in MinD LowD MedD HigD MaxD:

    dsip closed-loop --layout L --density D --duration 1000 --seed 0 --param use_cbs=false \\
        --param phase_starving_preempts=true  --out runs/s29/def-LD-s0     # the old default
    dsip closed-loop --layout L --density D --duration 1000 --seed 0 --param use_cbs=false \\
        --param phase_starving_preempts=false --out runs/s29/np-LD-s0      # the default since session 29

(the runs of session 29 were made before the default changed, so its "def" runs gave no
``phase_starving_preempts`` and its "np" runs gave ``false``; 8-lane MedD and 4-lane MaxD are
session 28's runs of b6552e6, which plans the same, linked in as runs/s29/{def,np}-8MedD-s0 and
-4MaxD-s0). Runs made before the preemption counter (fe5780c) show "-" for it. Then, from
the checkout's root:

    .venv/bin/python docs/results/closed-loops-s29.py [RUNS_DIR]

prints the markdown table of docs/planner.md ("Measured figures of session 29") and the
differences, new default minus old and new default minus the signal. The fixed-time figures are
the 1000 s seed-0 rows of docs/results/history.md (they do not depend on the planner).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fixed_time_1000s import DENSITIES, FIXED_TIME, KEYS  # beside this script


def load(runs: Path, variant: str, layout: int, density: str) -> dict | None:
    f = runs / f"{variant}-{layout}{density}-s0" / "closed_loop.json"
    return json.loads(f.read_text()) if f.exists() else None


def row(setting: str, name: str, figures, switches="-", preemptions="-", gaps="0") -> str:
    tl, dd, tot, v, q = figures
    return (f"| {setting} | {name} | {tl:.2f} | {dd:.1f} | {tot:.1f} | {v:.2f} | {q:.0f} | {switches} | "
            f"{preemptions} | {gaps} |")


def main(argv: list[str]) -> int:
    runs = Path(argv[1] if len(argv) > 1 else "runs/s29")
    print("| setting (seed 0) | phase_starving_preempts | mean time loss s | mean depart delay s | "
          "mean total delay s | mean speed m/s | veh/h | phase switches | preemptions | "
          "gap violations (min m) |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    diffs = []
    for layout in (4, 6, 8):
        for density in DENSITIES:
            old, new = load(runs, "def", layout, density), load(runs, "np", layout, density)
            if old is None and new is None:
                continue
            setting = f"{layout} {density}"
            got = {}
            for name, j in (("`true` (old default)", old), ("`false` (new default)", new)):
                if j is None:
                    continue
                m, p = j["metrics"], j["planner"]
                got[name] = tuple(m[k] for k in KEYS)
                print(row(setting, name, got[name], p["phase_switches"], p.get("phase_preemptions", "-"),
                          f"{m['gap_violations']} ({m['min_gap_m']:.3f})"))
            ft = FIXED_TIME[(layout, density)]
            print(row(setting, "fixed-time", ft))
            if len(got) == 2:
                a, b = got.values()
                diffs.append((setting, b[0] - a[0], b[4] / a[4] - 1, b[0] - ft[0], b[1] - ft[1], b[2] - ft[2],
                              b[4] / ft[4]))
    print()
    print("| setting | new - old: time loss s | veh/h | "
          "new - signal: time loss / depart delay / total delay s | veh/h, % of the signal's |")
    print("|---|---|---|---|---|")
    for setting, dtl, dq, ftl, fdd, ftot, fq in diffs:
        print(f"| {setting} | {dtl:+.2f} | {100 * dq:+.1f} % | {ftl:+.1f} / {fdd:+.1f} / {ftot:+.1f} | "
              f"{100 * fq:.0f} % |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
