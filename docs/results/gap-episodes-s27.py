"""Session 27: a closed loop (as ``dsip closed-loop``) that prints every new gap-violation episode.

Usage: .venv/bin/python docs/results/gap-episodes-s27.py LAYOUT DENSITY SEED DURATION_S [NAME=VALUE ...]
e.g.   .venv/bin/python docs/results/gap-episodes-s27.py 8 MedD 3 1000 use_cbs=false phase_demand_range_m=250

For each pair that comes closer than 1.5 m (the run metric's threshold) it prints the time, the
two vehicles, the gap, their lanes and speeds, and the last command each got (mode, reason);
then the run's metrics. It wraps ``MetricsCollector`` and ``SumoSession.apply_command`` of this
checkout for the one process; nothing in the repository changes.
"""

import json
import sys

import numpy as np

from dsip_ros.commands.closed_loop import planner_config
from planner_node.closed_loop import run_closed_loop
from planner_node.node import build_low_level
from planner_node.query import Planner
from sim_bridge import metrics as M
from sim_bridge import session as S
from sim_bridge.scenario import ScenarioSpec, generate_scenario

layout, density, seed, dur = int(sys.argv[1]), sys.argv[2], int(sys.argv[3]), float(sys.argv[4])
params = sys.argv[5:]
last_cmd: dict[str, tuple] = {}
orig_gaps, orig_apply = M.MetricsCollector._update_gaps, S.SumoSession.apply_command
now = {"t": 0.0}
orig_update = M.MetricsCollector.update


def update(self, snapshot, *a, **k):
    now["t"] = snapshot.time_s
    return orig_update(self, snapshot, *a, **k)


def apply(self, cmd):
    last_cmd[cmd.vehicle_id] = (cmd.mode, cmd.reason)
    return orig_apply(self, cmd)


def gaps(self, vehicles, ids):
    before = set(self._close_pairs)
    orig_gaps(self, vehicles, ids)
    new = self._close_pairs - before
    if not new:
        return
    by = {v.id: v for v in vehicles}
    arr = np.array([(v.x_m, v.y_m, v.heading_rad, v.length_m, v.width_m) for v in vehicles])
    i, j, g = M.pairwise_gaps(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3], arr[:, 4])
    for a, b in sorted(new):
        ia, ib = ids.index(a), ids.index(b)
        sel = ((i == ia) & (j == ib)) | ((i == ib) & (j == ia))
        va, vb = by[a], by[b]
        print(json.dumps({"t_s": round(now["t"], 1), "a": a, "b": b, "gap_m": float(g[sel].min()),
                          "lanes": [va.lane_id, vb.lane_id], "speeds_mps": [va.speed_mps, vb.speed_mps],
                          "commands": [last_cmd.get(a), last_cmd.get(b)]}), flush=True)


M.MetricsCollector.update = update
M.MetricsCollector._update_gaps = gaps
S.SumoSession.apply_command = apply
cfg = planner_config(params)
spec = ScenarioSpec.from_layout(layout, density=density, seed=seed, controller="dsip", duration_s=dur)
res = run_closed_loop(generate_scenario(spec), Planner(cfg, build_low_level(cfg)), dur)
print(json.dumps({k: res.metrics.get(k) for k in ("vehicles_arrived", "mean_time_loss_s", "gap_violations",
                                                  "min_gap_m", "sumo_collisions")}))
