"""The phases a DSIP run served, from its query log (session 33).

Usage: .venv/bin/python docs/results/phase-log-s33.py RUN_DIR [RUN_DIR ...]

RUN_DIR is a ``dsip run`` output directory (a row of ``dsip experiments``) made since b6f62a5:
its ``planner_queries.csv`` has each query's active phase (``phase``, -1 for none) and its
``planner.json`` each phase's movements (``phase_movements``). Prints, per phase, how often it
was made active and for how long in all (simulated seconds: the steps between the queries at
which it became and stopped being active, at 0.1 s a step), and the first 12 phases in order,
each named by the incoming lanes of its movements that are not in every phase.
"""

from __future__ import annotations

import collections
import csv
import json
import sys
from pathlib import Path

STEP_S = 0.1


def phase_runs(rows: list[dict]) -> list[tuple[int, int, int]]:
    """(phase, first step, step at which the next phase began) for each stretch of one phase."""
    runs: list[tuple[int, int, int]] = []
    for r in rows:
        phase, step = int(r["phase"]), int(r["step"])
        if phase < 0:
            continue
        if runs and runs[-1][0] == phase:
            runs[-1] = (phase, runs[-1][1], step)
        else:
            if runs:
                runs[-1] = (runs[-1][0], runs[-1][1], step)
            runs.append((phase, step, step))
    return runs


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    for d in map(Path, argv):
        planner = json.loads((d / "planner.json").read_text())
        phases = planner.get("phase_movements")
        with open(d / "planner_queries.csv", newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        if not phases or not rows or "phase" not in rows[0]:
            print(f"{d}: no phase log (a run made before b6f62a5, or without phases)")
            continue
        everywhere = set.intersection(*(set(p) for p in phases))
        names = [" ".join(sorted(m.split("->")[0] for m in p if m not in everywhere)) or "-" for p in phases]
        runs = phase_runs(rows)
        times = collections.Counter(p for p, _, _ in runs)
        total = collections.Counter()
        for p, a, b in runs:
            total[p] += (b - a) * STEP_S
        print(f"{d}: {len(runs) - 1} switches over {len(rows)} queries")
        for p, secs in sorted(total.items(), key=lambda kv: -kv[1]):
            print(f"  {names[p]:30s} {times[p]:4d} times {secs:7.1f} s")
        print("  in order:", " | ".join(names[p] for p, _, _ in runs[:12]))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
