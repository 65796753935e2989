"""Incremental re-planning: which verified trajectories a query keeps."""

import numpy as np

from dsip_ros.types import VehicleState
from planner_node.config import PlannerConfig
from planner_node.intake.confirmation import VehicleTask
from planner_node.sampling.trajectories import Trajectories

CFG = PlannerConfig()
T = CFG.horizon_points
DT = CFG.time_step_s
PATH = np.column_stack([np.arange(-100.0, 100.0), np.zeros(200)])     # along x, 1 m spacing


def task(vid: str, x_m: float, v_mps: float) -> VehicleTask:
    state = VehicleState(vid, x_m, 0.0, 0.0, v_mps, 0.0, "in_0", ("in", "out"))
    return VehicleTask(state, PATH[PATH[:, 0] >= x_m - 1e-9], 13.89)


def kept_over_queries(s_m: np.ndarray, v_mps: float, x0_m: float, queries: int) -> list[bool]:
    """Keep a trajectory of progress ``s_m`` once, then ask for it ``queries`` times as the vehicle
    drives it exactly (no booking change): whether each query kept it."""
    trajs = Trajectories(CFG, sampler=None)
    trajs.begin(0.0)
    xy = np.column_stack([x0_m + s_m, np.zeros(T)])
    trajs.keep([task("a", x0_m, v_mps)], xy[None], s_m[None], np.array([True]), np.array([True]))
    out = []
    for q in range(1, queries + 1):
        now = q * CFG.plan_every_steps * DT
        trajs.begin(now)
        x = float(np.interp(now, np.arange(T) * DT, x0_m + s_m))
        cand, keep = trajs.kept([task("a", x, v_mps)], np.array([False]))
        out.append(bool(keep[0]))
        if keep[0]:
            s = trajs.progress(cand)
            trajs.keep([task("a", x, v_mps)], cand, s, np.array([True]), np.array([False]))
    return out


def test_a_moving_trajectory_is_kept_for_at_most_keep_max_queries():
    s = 10.0 * np.arange(T) * DT                     # 10 m/s throughout
    kept = kept_over_queries(s, 10.0, -60.0, CFG.keep_max_queries + 2)
    assert kept == [True] * CFG.keep_max_queries + [False, False]


def test_a_vehicle_standing_in_a_queue_keeps_its_standstill_past_the_age_limit():
    s = np.zeros(T)                                  # waiting at its line the whole horizon
    assert kept_over_queries(s, 0.0, -5.0, CFG.keep_max_queries + 3) == [True] * (CFG.keep_max_queries + 3)


def test_a_vehicle_at_the_kept_place_but_another_speed_is_sampled_again():
    """A vehicle that drove another plan (a lost one) may pass the kept trajectory's point at
    another speed: keeping it would make the next plan jump in speed."""
    s = 10.0 * np.arange(T) * DT
    trajs = Trajectories(CFG, sampler=None)
    trajs.begin(0.0)
    xy = np.column_stack([-60.0 + s, np.zeros(T)])
    trajs.keep([task("a", -60.0, 10.0)], xy[None], s[None], np.array([True]), np.array([True]))
    now = CFG.plan_every_steps * DT
    trajs.begin(now)
    x = -60.0 + 10.0 * now
    assert trajs.kept([task("a", x, 10.0)], np.array([False]))[1][0]
    trajs.begin(now)
    assert not trajs.kept([task("a", x, 10.5)], np.array([False]))[1][0]
