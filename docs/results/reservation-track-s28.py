"""Session 28: a closed loop (as ``dsip closed-loop``, without ROS) that prints, for some vehicles,
their reservation state at every query from a given time on.

Usage: .venv/bin/python docs/results/reservation-track-s28.py LAYOUT DENSITY SEED STOP_S FROM_S IDS
           [--old-hold] [NAME=VALUE ...]
e.g.   .venv/bin/python docs/results/reservation-track-s28.py 8 MedD 0 244 229 NL.11,WL.14,WL.15 \\
           --old-hold use_cbs=false phase_starving_preempts=false

The scenario is the one of a 1000 s run (the demand depends on the duration), simulated up to
STOP_S. Each line: the query time, the active phase, and for each vehicle of IDS on a junction
movement its ``u`` (front along its movement from the junction entry, m), speed, admission rank
(-1: not admitted) and hold (m from its front to its hold line; inf: none). ``--old-hold``
restores the holds of sessions 5-27 (clipped at 0 instead of at ``-HOLD_TOLERANCE_M`` behind a
vehicle past its line) by setting ``planner_node.reservation.HOLD_TOLERANCE_M`` to 0 in this
process; nothing in the repository changes.
"""

import sys

import numpy as np

from dsip_ros.commands.closed_loop import planner_config
from planner_node import reservation as R
from planner_node.closed_loop import run_closed_loop
from planner_node.node import build_low_level
from planner_node.query import Planner
from sim_bridge.scenario import ScenarioSpec, generate_scenario

layout, density, seed = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
stop_s, from_s, ids = float(sys.argv[4]), float(sys.argv[5]), set(sys.argv[6].split(","))
rest = sys.argv[7:]
if "--old-hold" in rest:
    rest.remove("--old-hold")
    R.HOLD_TOLERANCE_M = 0.0
cfg = planner_config(rest)
orig_update = R.Reservations.update


def update(self, tasks, now_s=None):
    view = orig_update(self, tasks, now_s)
    if now_s >= from_s:
        out = []
        for b, task in enumerate(tasks):
            k = view.movement[b]
            if task.state.id in ids and k >= 0:
                u = self.table.movements[k].progress_m(np.array([task.state.x_m, task.state.y_m]))
                out.append(f"{task.state.id} u={u:.2f} v={task.state.speed_mps:.3f} "
                           f"rank={view.rank[b]} hold={view.hold_m[b]:.2f}")
        phase = None if self.phases is None else self.phases.active
        print(f"t={now_s:.1f} phase={phase} " + " | ".join(sorted(out)), flush=True)
    return view


R.Reservations.update = update
spec = ScenarioSpec.from_layout(layout, density=density, seed=seed, controller="dsip", duration_s=1000.0)
run_closed_loop(generate_scenario(spec), Planner(cfg, build_low_level(cfg)), stop_s)
