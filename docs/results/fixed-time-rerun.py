"""The fixed-time signal's 1000 s seed-0 rows run again, against the figures the earlier sessions
recorded (fixed_time_1000s.py, from docs/results/history.md).

Session 32 ran them once more, after its DSIP rows and alone, from the checkout's root:

    dsip experiments --duration 1000 --seeds 0 --controllers fixed-time --out runs/s32/ft-s0
    .venv/bin/python docs/results/fixed-time-rerun.py [RUNS_DIR]     # default: runs/s32/ft-s0

It prints, per setting, the recorded and the rerun figures and their largest difference, and the
figures the recorded rows lack: the depart delay with the vehicles still waiting to enter
(``mean_depart_delay_incl_waiting_s``), the vehicles departed and still waiting, gap violations
and abrupt decelerations. It exits 1 when a figure differs by more than 0.01 (the recorded rows
are rounded to two decimals), so a change in what the signal does shows, or when a row is missing.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from fixed_time_1000s import DENSITIES, FIXED_TIME, KEYS  # beside this script


def main(argv: list[str]) -> int:
    runs = Path(argv[1]) if len(argv) > 1 else Path("runs/s32/ft-s0")
    print("| setting | recorded: time loss / depart delay / total delay / speed / veh/h | rerun | "
          "largest difference | depart delay incl. waiting s | departed / waiting | gap violations | "
          "abrupt decel. | wall min |")
    print("|---|---|---|---|---|---|---|---|---|")
    worst, missing = 0.0, []
    for layout in (4, 6, 8):
        for density in DENSITIES:
            path = runs / f"L{layout}-{density}-s0-fixed-time-1000s" / "metrics.json"
            if not path.exists():
                missing.append(path.parent.name)
                continue
            m = json.loads(path.read_text())
            rerun = tuple(m[k] for k in KEYS)
            recorded = FIXED_TIME[(layout, density)]
            diff = max(abs(a - b) for a, b in zip(rerun, recorded, strict=True))
            worst = max(worst, diff)
            print(f"| {layout} {density} | {' / '.join(f'{x:.2f}' for x in recorded)} | "
                  f"{' / '.join(f'{x:.2f}' for x in rerun)} | {diff:.3f} | "
                  f"{m['mean_depart_delay_incl_waiting_s']:.2f} | {m['vehicles_departed']} / "
                  f"{m['vehicles_waiting_to_enter']} | {m['gap_violations']} | "
                  f"{m['abrupt_decelerations']} | {m['wall_time_s'] / 60:.1f} |")
    if missing:
        print(f"\nnot run (no metrics.json under {runs}): {', '.join(missing)}")
    print(f"\nlargest difference from the recorded figures: {worst:.3f}")
    return 1 if worst > 0.01 or missing else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
