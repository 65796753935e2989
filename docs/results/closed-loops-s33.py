"""Session 33's closed loops without CBS (1000 s, seed 0) against the default's of session 29.

The runs, from the checkout's root (each as ``dsip closed-loop``; two side by side on the 2-core
dev box: without CBS a closed loop plans the same whatever the machine's speed):

    dsip closed-loop --layout L --density D --duration 1000 --seed 0 --param use_cbs=false \\
        --param phase_green_from_crossing=true --out runs/s33/cross-LD-s0     # L D: 6 LowD, 6 HigD, 6 MaxD
    dsip closed-loop ... --param phase_max_green_s=30 --out runs/s33/g30-LD-s0   # 6 HigD, 6 LowD, 8 MedD

and ``runs/s33/wait-6HigD-s0`` with ``docs/results/phase-rank-by-wait-s33.patch`` applied and
``--param phase_rank_by_wait=true``. This session made them through a wrapper of the same loop
that also recorded the phase switches (``docs/results/phase-start-s33.py`` is its final form):
its directories hold ``phases.json`` and ``tripinfo.xml`` instead of ``closed_loop.json`` and
``sumo/tripinfo.xml``; this script reads either. The default's runs are session 29's
``runs/s29/np-LD-s0`` (the wrapper's run of the default at 6-lane HigD gave its figures exactly,
SUMO's warning count aside: session 29's counter missed the log's last block).

    .venv/bin/python docs/results/closed-loops-s33.py [RUNS_DIR]

prints the markdown table of docs/planner.md ("Measured figures of session 33"): the run's
figures, and the vehicles arrived per lane, fewest to most, over the four left-turn lanes and
over the straight lanes (one an approach at 6 lanes, two at 8; SUMO's tripinfo, by departure
lane).
"""

from __future__ import annotations

import collections
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

RUNS = Path(sys.argv[1]) if len(sys.argv) > 1 else Path("runs")
ROWS = [  # (setting, variant, directory under RUNS)
    ("6 LowD", "default", "s29/np-6LowD-s0"), ("6 LowD", "green_from_crossing", "s33/cross-6LowD-s0"),
    ("6 LowD", "max_green_s=30", "s33/g30-6LowD-s0"),
    ("6 HigD", "default", "s29/np-6HigD-s0"), ("6 HigD", "green_from_crossing", "s33/cross-6HigD-s0"),
    ("6 HigD", "max_green_s=30", "s33/g30-6HigD-s0"), ("6 HigD", "rank_by_wait (patch)", "s33/wait-6HigD-s0"),
    ("6 MaxD", "default", "s29/np-6MaxD-s0"), ("6 MaxD", "green_from_crossing", "s33/cross-6MaxD-s0"),
    ("8 MedD", "default", "s29/np-8MedD-s0"), ("8 MedD", "max_green_s=30", "s33/g30-8MedD-s0"),
]


def load(d: Path) -> tuple[dict, Path] | None:
    if (d / "phases.json").exists():
        return json.loads((d / "phases.json").read_text())["metrics"], d / "tripinfo.xml"
    if (d / "closed_loop.json").exists():
        return json.loads((d / "closed_loop.json").read_text())["metrics"], d / "sumo" / "tripinfo.xml"
    return None


def arrived_by_lane(tripinfo: Path) -> collections.Counter:
    trips = ET.parse(tripinfo).getroot().iter("tripinfo")
    return collections.Counter(t.get("departLane") for t in trips if float(t.get("arrival")) >= 0)


def spread(counts: collections.Counter, index: str) -> str:
    """Fewest-most arrived over the lanes ``*_in_<index>`` (lane 0: right turns; the left turn is the
    highest index, the straights the ones between)."""
    values = [n for lane, n in counts.items() if lane.rsplit("_", 1)[1] == index]
    return f"{min(values)}-{max(values)}"


print("| setting (seed 0) | planner | arrived | mean time loss s | mean depart delay s | mean total delay s "
      "| mean speed m/s | veh/h | left-turn lanes arrived | straight lanes arrived | gap violations |")
print("|---|---|---|---|---|---|---|---|---|---|---|")
missing = []
for setting, variant, sub in ROWS:
    got = load(RUNS / sub)
    if got is None:
        missing.append(sub)
        continue
    m, tripinfo = got
    counts = arrived_by_lane(tripinfo)
    left = str(max(int(lane.rsplit("_", 1)[1]) for lane in counts))
    straights = [n for lane, n in counts.items() if lane.rsplit("_", 1)[1] not in ("0", left)]
    print(f"| {setting} | {variant} | {m['vehicles_arrived']} | {m['mean_time_loss_s']:.2f} | "
          f"{m['mean_depart_delay_s']:.1f} | {m['mean_total_delay_s']:.1f} | {m['mean_speed_mps']:.2f} | "
          f"{m['throughput_veh_per_h']:.0f} | {spread(counts, left)} | {min(straights)}-{max(straights)} | "
          f"{m['gap_violations']} |")
if missing:
    sys.exit(f"not run: {', '.join(missing)}")
