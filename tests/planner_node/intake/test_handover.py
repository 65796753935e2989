import math

import pytest

from planner_node.intake import handover as h


def test_krauss_safe_speed_keeps_min_gap_plus_tau_v_behind_a_leader_at_the_same_speed():
    # the steady state of the continuous Krauss model: gap = minGap + tau v exactly
    v = 13.0
    assert h.krauss_safe_speed_mps(h.SUMO_MIN_GAP_M + h.SUMO_TAU_S * v, v) == pytest.approx(v)
    assert h.krauss_safe_speed_mps(math.inf, math.inf) == math.inf          # nothing ahead
    assert h.krauss_safe_speed_mps(1.0, 0.0) == 0.0       # below minGap behind a standing leader
    # a longer headway wants a longer gap (what SUMO itself brakes: test_handover_sumo.py)
    assert h.krauss_safe_speed_mps(2.5, v, tau_s=0.3) < v - 0.45 < v - 0.3 < h.krauss_safe_speed_mps(2.5, v)


def test_handover_brake_is_what_sumo_would_need_in_the_first_step():
    step = 0.1
    same_speed_1_6m = h.handover_brake_mps2(h.ExitGap(40.0, 1.6, 13.0), 13.0, step)
    same_speed_2_5m = h.handover_brake_mps2(h.ExitGap(40.0, 2.5, 13.0), 13.0, step)
    closing = h.handover_brake_mps2(h.ExitGap(40.0, 6.0, 6.0), 13.0, step)
    assert same_speed_1_6m > h.RELEASE_MAX_BRAKE_MPS2 >= same_speed_2_5m > 0
    assert closing > 9.0                                   # beyond SUMO's emergency deceleration
    assert h.handover_brake_mps2(h.ExitGap(40.0, math.inf, math.inf), 13.0, step) == 0.0
    assert h.handover_brake_mps2(h.ExitGap(40.0, 1.6, 13.0), math.nan, step) == 0.0   # no speed: standing
    with pytest.raises(ValueError, match="step_s"):
        h.handover_brake_mps2(h.ExitGap(40.0, 1.6, 13.0), 13.0, 0.0)


def test_the_planner_assumes_the_car_following_the_bridge_gives_released_vehicles():
    from sim_bridge import session

    assert h.SUMO_TAU_S == session.RELEASED_TAU_S
    assert h.SUMO_MIN_GAP_M == session.RELEASED_MIN_GAP_M
