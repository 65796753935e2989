import math

import numpy as np
import pytest

from planner_node.windows.profiles import Limits, Profile, cruise_arrival_s, cruise_profile, stop_profile

LIM = Limits()


def test_a_cruise_profile_reaches_its_zone_later_the_slower_it_approaches_and_at_that_speed():
    arrivals = []
    for v_c in (13.89, 10.0, 6.0, 3.0):
        prof = cruise_profile(-120.0, 13.89, v_c, 0.0, 20.0, 13.89, 13.89, LIM)
        t_go = float(prof.t_at(0.0))
        arrivals.append(t_go)
        assert float(prof.u_at(t_go)) == pytest.approx(0.0, abs=1e-6)
        assert float(prof.v_at(t_go)) == pytest.approx(v_c, abs=1e-6)     # it arrives at speed
        assert cruise_arrival_s(-120.0, 13.89, v_c, 0.0, 13.89, 13.89, LIM) == pytest.approx(t_go)
    assert np.all(np.diff(arrivals) > 0)


def test_profiles_keep_their_bounds_and_never_go_backwards():
    tt = np.arange(0, 60, 0.1)
    for prof in (cruise_profile(-80.0, 2.0, 13.89, 0.0, 20.0, 6.6, 13.89, LIM),
                 cruise_profile(-30.0, 13.89, 13.89, 0.0, 20.0, 6.6, 13.89, LIM),
                 stop_profile(-60.0, 12.0, -1.0, 15.0, 20.0, 13.89, 13.89, LIM)):
        u, v = prof.u_at(tt), prof.v_at(tt)
        assert np.all(np.diff(u) >= -1e-9)
        assert np.all(v >= -1e-9) and np.all(v <= 13.89 + 1e-6)
        assert np.all(np.abs(prof.a_mps2) <= LIM.stop_decel_mps2 + 1e-9)


def test_a_turn_is_entered_at_its_curve_speed():
    prof = cruise_profile(-100.0, 13.89, 13.89, 0.0, 15.0, 6.6, 13.89, LIM)
    assert float(prof.v_at(prof.t_at(0.0))) == pytest.approx(6.6, abs=1e-6)
    assert float(prof.v_at(prof.t_at(15.0))) <= 6.6 + 1e-6


def test_a_stop_profile_stands_at_its_line_until_it_may_go():
    prof = stop_profile(-60.0, 12.0, -1.0, 15.0, 20.0, 13.89, 13.89, LIM)
    assert prof.stops
    assert float(prof.u_at(10.0)) == pytest.approx(-1.0, abs=1e-6)
    assert float(prof.v_at(14.9)) == pytest.approx(0.0, abs=1e-9)
    assert float(prof.v_at(16.0)) > 0
    assert float(prof.t_at(0.0)) > 15.0


def test_t_at_inverts_u_at():
    prof = cruise_profile(-100.0, 5.0, 9.0, 0.0, 15.0, 6.6, 13.89, LIM)
    for t in (0.5, 3.0, 8.0, 20.0):
        assert float(prof.t_at(prof.u_at(t))) == pytest.approx(t, abs=1e-6)
    assert float(prof.t_at(-200.0)) == 0.0


def test_bad_limits_are_refused():
    with pytest.raises(ValueError, match="accel_mps2"):
        Limits(accel_mps2=0.0)


def test_scalar_queries_give_the_floats_of_the_array_path():
    """``Profile``'s pure-Python path for one time or position against its NumPy path, to the bit,
    on random profiles of both families and at their segment boundaries."""
    rng = np.random.default_rng(3)
    lim = Limits()
    for _ in range(200):
        u0 = float(rng.uniform(-120.0, -1.0))
        v0 = float(rng.uniform(0.0, 13.89))
        if rng.random() < 0.5:
            prof = cruise_profile(u0, v0, float(rng.uniform(2.0, 13.89)), 0.0, 20.0, 8.0, 13.89, lim)
        else:
            prof = stop_profile(u0, v0, -1.0, float(rng.uniform(0.0, 20.0)), 20.0, 8.0, 13.89, lim)
        ts = np.concatenate([rng.uniform(-1.0, 40.0, 20), prof.t_s])
        us = np.concatenate([rng.uniform(u0 - 5.0, 60.0, 20), prof.u_m, [u0]])
        for name, xs in (("u_at", ts), ("v_at", ts), ("t_at", us)):
            array = getattr(prof, name)(xs)
            one = np.array([getattr(prof, name)(float(x)) for x in xs])
            assert one.tobytes() == np.asarray(array, dtype=float).tobytes(), name
            assert isinstance(getattr(prof, name)(np.float64(xs[0])), float)


def test_a_stop_that_ends_at_the_target_reaches_it_despite_rounding():
    """A profile that brakes to rest a rounding error past u = 0 reaches u = 0 at its stop: the
    discriminant of that segment comes out a hair below zero, which must not read as never
    (an infinite arrival crashed the booking's leader check at 4-lane MedD)."""
    t = np.array([0.0, 2.44611179, 2.44611179, 4.89229289, 8.40841139, 14.15229289])
    u = np.array([-8.975702934689423, -4.487851467344711, -4.487851467344711, 8.881784197001252e-16,
                  9.27231699, 64.3107])
    v = np.array([1.0395754777903221e-04, 3.66927165, 3.66927165, 4.440892098500626e-16, 5.27417775,
                  13.89])
    a = np.array([1.5, 0.0, -1.5, 1.5, 1.5, 0.0])
    # the braking segment as the builder makes it: from 3.669 m/s to rest over the last 4.488 m
    a[2] = -(v[2] ** 2) / (2 * (u[3] - u[2])) * (1 + 1e-12)
    prof = Profile(t, u, v, a, stops=True)
    assert math.isfinite(prof.t_at(0.0))
    assert prof.t_at(0.0) <= t[3] + 1e-6
    assert np.isfinite(prof.t_at(np.array([0.0, -1.0])).all())
