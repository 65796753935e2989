"""Session 33: how late each movement starts after its phase begins (a closed loop without ROS).

Usage: .venv/bin/python docs/results/phase-start-s33.py LAYOUT DENSITY SEED DURATION_S OUT_DIR \
           [NAME=VALUE ...]
e.g.   .venv/bin/python docs/results/phase-start-s33.py 6 HigD 0 1000 runs/s33/start-6HigD-s0 use_cbs=false

Runs ``dsip closed-loop``'s loop (``planner_node.closed_loop``) with SUMO's outputs kept in OUT_DIR
(new or empty) and wraps ``PhaseScheduler.update`` of this checkout for the one process, so it
sees every switch and the crossing flags the reservations hand it (a vehicle of the movement
past its stop line). For every movement that crosses another (the right turns are in every
phase) it prints the vehicles of its lane that arrived (SUMO's tripinfo), the seconds its phases
were active, how often a phase newly served it, and the start lag: the median and 90th
percentile, over those switches, of the time from the switch to the query at which its first
vehicle was past its stop line (switches after which none crossed before the phase ended are
counted apart). Then the phases in the order they were made active, the first 12 switches.
Nothing in the repository changes; OUT_DIR/phases.json keeps the switches and the metrics.
"""

import collections
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from dsip_ros.commands.closed_loop import planner_config
from planner_node import phases as P
from planner_node.closed_loop import run_closed_loop
from planner_node.node import build_low_level
from planner_node.query import Planner
from sim_bridge.scenario import ScenarioSpec, generate_scenario

layout, density, seed, dur = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
out = Path(sys.argv[5])
if out.exists() and any(out.iterdir()):
    sys.exit(f"{out} exists and is not empty: give a new directory")
cfg = planner_config(sys.argv[6:])
switches = []          # (time, new phase, ended phase)
lags = collections.defaultdict(list)          # movement -> start lag after each switch serving it anew
never = collections.Counter()                 # movement -> switches after which none of it crossed
pending: dict[int, float] = {}                # movement -> switch time, until a vehicle of it crosses
orig_update = P.PhaseScheduler.update


def update(self, now_s, demand, wait_s, crossing=None):
    before = self.active
    was = self.allowed()
    allowed = orig_update(self, now_s, demand, wait_s, crossing)
    crossing = np.zeros(self.n_movements, bool) if crossing is None else np.asarray(crossing, bool)
    if self.active != before:
        for k in pending:
            never[k] += 1
        pending.clear()
        switches.append((now_s, self.active, before))
        for k in np.nonzero(allowed & ~was & (np.asarray(demand) > 0))[0]:
            pending[int(k)] = now_s
    for k in [k for k in pending if crossing[k]]:
        lags[k].append(now_s - pending.pop(k))
    return allowed


P.PhaseScheduler.update = update
planner = Planner(cfg, build_low_level(cfg))
spec = ScenarioSpec.from_layout(layout, density=density, seed=seed, controller="dsip", duration_s=dur)
result = run_closed_loop(generate_scenario(spec), planner, dur, output_dir=out)

table = planner._reservations.table
sched = planner._reservations.phases
names = [f"{m.lanes[0]}->{m.lanes[-1]}" for m in table.movements]
everywhere = set.intersection(*(set(p) for p in sched.phases))
trips = ET.parse(out / "tripinfo.xml").getroot().iter("tripinfo")
arrived = collections.Counter(t.get("departLane") for t in trips if float(t.get("arrival")) >= 0)
green = np.zeros(len(names))
for (t0, phase, _), t1 in zip(switches, [s[0] for s in switches[1:]] + [dur], strict=True):
    green[list(sched.phases[phase])] += t1 - t0
m = result.metrics
print(f"{layout}-lane {density} seed {seed}, {dur:.0f} s, {' '.join(sys.argv[6:]) or 'default settings'}: "
      f"{m['vehicles_arrived']} arrived, mean time loss {m['mean_time_loss_s']:.2f} s, "
      f"{len(switches) - 1} switches")
print("| movement | arrived | green s | served anew | start lag p50 s | p90 s | none crossed |")
print("|---|---|---|---|---|---|---|")
for k, name in enumerate(names):
    if k in everywhere:
        continue
    lag = np.array(lags[k]) if lags[k] else np.array([np.nan])
    print(f"| {name} | {arrived[table.movements[k].lanes[0]]} | {green[k]:.1f} | {len(lags[k]) + never[k]} | "
          f"{np.median(lag):.1f} | {np.percentile(lag, 90):.1f} | {never[k]} |")
order = [" ".join(sorted(names[k].split("->")[0] for k in sched.phases[p] if k not in everywhere))
         for _, p, _ in switches[:12]]
print("phases in order:", " | ".join(order))
(out / "phases.json").write_text(json.dumps({
    "movements": names, "phases": [sorted(p) for p in sched.phases],
    "switches": switches, "lags": {names[k]: v for k, v in lags.items()}, "metrics": m}, indent=1))
