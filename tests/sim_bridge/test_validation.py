"""Command validation: every bad input gets its own reason; good commands pass."""

from __future__ import annotations

import math

import pytest

from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, VehicleCommand
from sim_bridge import validation as v

LIMITS = v.ValidationLimits(bounds_m=(-200.0, -200.0, 200.0, 200.0), speed_limit_mps=13.89, step_length_s=0.1)
POSITIONS = {"a": (10.0, -1.75), "b": (-50.0, 1.75)}


def check(cmd: VehicleCommand, step: int = 7) -> v.Verdict:
    return v.validate_command(cmd, expected_step=step, positions_m=POSITIONS, departed_ids={"gone"},
                              limits=LIMITS)


def cmd(vid="a", step=7, mode=MODE_TRAJECTORY, x=11.0, y=-1.75, heading=0.0, speed=10.0) -> VehicleCommand:
    return VehicleCommand(vehicle_id=vid, step=step, mode=mode, x_m=x, y_m=y, heading_rad=heading,
                          speed_mps=speed)


def test_good_commands_pass():
    assert check(cmd()).accepted
    assert check(cmd(heading=math.nan, speed=math.nan)).accepted   # optional fields may be unset
    assert check(VehicleCommand("b", 7, MODE_SUMO)).accepted           # fallback needs no target


@pytest.mark.parametrize("bad, reason", [
    (cmd(x=math.nan), v.REASON_NONFINITE),
    (cmd(y=math.inf), v.REASON_NONFINITE),
    (cmd(heading=-math.inf), v.REASON_NONFINITE),
    (cmd(speed=math.inf), v.REASON_NONFINITE),
    (cmd(vid="ghost"), v.REASON_UNKNOWN_VEHICLE),
    (cmd(vid="gone"), v.REASON_DEPARTED_VEHICLE),
    (VehicleCommand("gone", 7, MODE_SUMO), v.REASON_DEPARTED_VEHICLE),
    (cmd(x=500.0), v.REASON_OFF_MAP),
    (cmd(x=10.0, y=-206.0), v.REASON_OFF_MAP),
    (cmd(x=30.0), v.REASON_IMPOSSIBLE_JUMP),
    (cmd(step=6), v.REASON_WRONG_STEP),
    (cmd(step=8), v.REASON_WRONG_STEP),
    (cmd(mode=9), v.REASON_BAD_MODE),
])
def test_each_bad_input_is_rejected_with_its_reason(bad, reason):
    verdict = check(bad)
    assert not verdict.accepted
    assert verdict.reason == reason
    assert verdict.detail


def test_jump_limit_is_speed_limit_plus_margin_times_factor():
    assert LIMITS.max_step_displacement_m == pytest.approx((13.89 + 5.0) * 0.1 * 3.0)
    edge = LIMITS.max_step_displacement_m
    assert check(cmd(x=10.0 + edge - 1e-6)).accepted
    assert check(cmd(x=10.0 + edge + 1e-3)).reason == v.REASON_IMPOSSIBLE_JUMP


def test_margin_outside_bounds_is_allowed():
    positions = {"a": (199.0, 0.0)}
    ok = v.validate_command(cmd(x=203.0, y=0.0), expected_step=7, positions_m=positions, departed_ids=set(),
                            limits=LIMITS)
    assert ok.accepted


@pytest.mark.parametrize("kwargs", [
    {"bounds_m": (0.0, 0.0, 0.0, 1.0)}, {"bounds_m": (0.0, 0.0, math.nan, 1.0)},
    {"speed_limit_mps": 0.0}, {"step_length_s": -0.1}, {"jump_factor": math.inf}, {"bounds_margin_m": -1.0},
])
def test_limits_validate_themselves(kwargs):
    base = {"bounds_m": (-1.0, -1.0, 1.0, 1.0), "speed_limit_mps": 10.0, "step_length_s": 0.1}
    with pytest.raises(ValueError):
        v.ValidationLimits(**{**base, **kwargs})


def test_rejection_counter_counts_by_reason():
    counter = v.RejectionCounter()
    for reason in (v.REASON_OFF_MAP, v.REASON_OFF_MAP, v.REASON_NONFINITE):
        counter.add(reason)
    d = counter.as_dict()
    assert counter.total == 3 and d[v.REASON_OFF_MAP] == 2 and d[v.REASON_NONFINITE] == 1
    assert set(d) == set(v.REASONS)


def test_a_vehicle_that_already_got_a_command_this_step_gets_no_second_one():
    def again(c: VehicleCommand) -> v.Verdict:
        return v.validate_command(c, expected_step=7, positions_m=POSITIONS, departed_ids={"gone"},
                                  limits=LIMITS, commanded_ids={"a"})

    assert again(cmd()).reason == v.REASON_DUPLICATE
    assert again(VehicleCommand("a", 7, MODE_SUMO)).reason == v.REASON_DUPLICATE
    assert again(cmd(step=6)).reason == v.REASON_WRONG_STEP       # a stale command stays stale
    assert again(cmd(vid="b", x=-49.0, y=1.75)).accepted            # the others are unaffected
