import numpy as np
import pytest

from planner_node.holds import SpliceSettings, cap_needed, splice_stops

T, DT = 64, 0.1
TT = np.arange(T) * DT
PATH = np.stack([np.arange(0.0, 200.0), np.zeros(200)], axis=1)


def _cruise(v_mps, x0=0.0):
    return np.stack([x0 + v_mps * TT, np.zeros(T)], axis=1)


def _speeds(xy):
    return np.hypot(*np.diff(xy, axis=0).T) / DT


def test_a_sample_past_a_far_hold_line_keeps_its_start_and_then_brakes_before_the_line():
    sample = _cruise(13.0)                                   # 81.9 m in the horizon
    out, spliced = splice_stops(sample[None], [PATH], np.array([75.0]), DT, SpliceSettings())
    assert spliced.tolist() == [True]
    xy = out[0]
    assert xy[:, 0].max() <= 75.0 + 1e-9                     # never past the line
    v = _speeds(xy)
    keep = np.nonzero(np.abs(xy[:, 0] - sample[:, 0]) > 1e-9)[0][0]
    assert keep >= SpliceSettings().min_keep_steps + 1        # the sample's own motion first
    assert np.all(np.diff(xy[:, 0]) >= -1e-12)               # no going back
    assert (-np.diff(v) / DT).max() <= 2.0 + 1e-6            # the tail brakes at most 2 m/s^2
    assert np.allclose(xy[:, 1], 0.0)                        # along the path


def test_a_sample_that_stays_before_its_line_or_has_none_is_untouched():
    samples = np.stack([_cruise(5.0), _cruise(13.0)])        # 31.5 m, 81.9 m
    out, spliced = splice_stops(samples, [PATH, PATH], np.array([40.0, np.inf]), DT, SpliceSettings())
    assert spliced.tolist() == [False, False]
    assert np.array_equal(out, samples)


def test_a_sample_too_close_to_brake_comfortably_is_left_for_the_walk_to_reject():
    # 20 m before the line at 13 m/s needs 4.2 m/s^2 at once: no splice, the sample still runs past
    out, spliced = splice_stops(_cruise(13.0)[None], [PATH], np.array([20.0]), DT, SpliceSettings())
    assert spliced.tolist() == [False]
    assert out[0, -1, 0] > 20.0


def test_only_vehicles_near_their_braking_point_or_starting_get_a_capped_goal():
    # reach at 13 m/s: 13^2 / (2 * 2) + 13 * 1 + 5 = 60.25 m; below 2 m/s (a queue starting) always
    got = cap_needed(np.array([60.0, 61.0, np.inf, 30.0, 30.0]), np.array([13.0, 13.0, 13.0, 1.0, 3.0]),
                     SpliceSettings())
    assert got.tolist() == [True, False, False, True, False]


@pytest.mark.parametrize("kw", [{"decel_mps2": 0.0}, {"decel_mps2": 6.0}, {"lead_s": -1.0},
                                {"min_keep_steps": 0}, {"slow_mps": -1.0}])
def test_bad_splice_settings_are_refused(kw):
    with pytest.raises(ValueError, match="hold splice"):
        SpliceSettings(**kw)


def test_the_planner_setting_reaches_the_splice_and_is_validated():
    from planner_node.config import PlannerConfig

    assert PlannerConfig(hold_splice_slow_mps=0.0).splice_settings().slow_mps == 0.0
    with pytest.raises(ValueError, match="slow_mps"):
        PlannerConfig(hold_splice_slow_mps=float("nan"))
