"""Session 27: a closed loop (as ``dsip closed-loop``) that records every phase switch, then sums them.

Usage: .venv/bin/python docs/results/phase-switches-s27.py LAYOUT DENSITY SEED DURATION_S [NAME=VALUE ...]
e.g.   .venv/bin/python docs/results/phase-switches-s27.py 8 MedD 3 1000 use_cbs=false

Prints, for every phase (its movements' incoming lanes, right turns left out), how often it was
made active and for how long in all, then why each switch happened: "wait bound" (a movement
outside the ended phase had demand and had waited ``phase_max_wait_s``), "max green" (the phase
had run ``phase_max_green_s``) or "gap-out" (its movements had no demand left). It wraps
``PhaseScheduler.update`` of this checkout for the one process; nothing in the repository changes.
"""

import collections
import sys

import numpy as np

from dsip_ros.commands.closed_loop import planner_config
from planner_node import phases as P
from planner_node.closed_loop import run_closed_loop
from planner_node.node import build_low_level
from planner_node.query import Planner
from sim_bridge.scenario import ScenarioSpec, generate_scenario

layout, density, seed, dur = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
cfg = planner_config(sys.argv[5:])
switches = []          # (time, new phase, ended phase, demand, wait)
orig_update = P.PhaseScheduler.update


def update(self, now_s, demand, wait_s):
    before = self.active
    allowed = orig_update(self, now_s, demand, wait_s)
    if self.active != before:
        switches.append((now_s, self.active, before, np.asarray(demand, float), np.asarray(wait_s, float)))
    return allowed


P.PhaseScheduler.update = update
planner = Planner(cfg, build_low_level(cfg))
spec = ScenarioSpec.from_layout(layout, density=density, seed=seed, controller="dsip", duration_s=dur)
run_closed_loop(generate_scenario(spec), planner, dur)

table = planner._reservations.table
sched = planner._reservations.phases
lanes = [m.lanes[0] for m in table.movements]
settings = cfg.phase_settings()


def name(phase: int) -> str:
    return " ".join(sorted(lanes[k] for k in sched.phases[phase] if not lanes[k].endswith("_0")))


served = collections.defaultdict(float)
times = collections.Counter()
ends = [t for t, *_ in switches[1:]] + [dur]
for (t0, phase, *_), t1 in zip(switches, ends, strict=True):
    served[name(phase)] += t1 - t0
    times[name(phase)] += 1
for phase, total in sorted(served.items(), key=lambda kv: -kv[1]):
    print(f"{phase:40s} {times[phase]:4d} times {total:7.1f} s")
reasons = collections.Counter()
for (t_new, _, ended, demand, wait), (t_start, *_r) in zip(switches[1:], switches[:-1], strict=True):
    outside = np.ones(len(lanes), dtype=bool)
    outside[list(sched.phases[ended])] = False
    if ((demand > 0) & outside & (wait >= settings.max_wait_s)).any():
        reasons["wait bound"] += 1
    elif t_new - t_start >= settings.max_green_s - 1e-6:
        reasons["max green"] += 1
    else:
        reasons["gap-out"] += 1
print(f"{len(switches) - 1} switches:", dict(reasons))
