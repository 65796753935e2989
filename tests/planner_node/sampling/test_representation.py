"""The decode is exact and the start inpainting fixes v(0) and a(0)."""

import numpy as np

from planner_node.sampling.representation import (
    ProfileSpec,
    build_condition,
    finite_difference_kinematics,
)


def test_constant_velocity_decodes_to_v_times_t():
    spec = ProfileSpec()
    t = spec.times()
    for v in (0.0, 3.7, 13.89):
        dec = spec.basis.decode(np.full(spec.n_ctrl, v))
        np.testing.assert_allclose(dec["s_m"], v * t, atol=1e-12)
        np.testing.assert_allclose(dec["v_mps"], v, atol=1e-12)
        np.testing.assert_allclose(dec["a_mps2"], 0.0, atol=1e-12)
        np.testing.assert_allclose(dec["jerk_mps3"], 0.0, atol=1e-10)


def test_decode_is_the_integral_of_the_spline():
    spec = ProfileSpec()
    rng = np.random.default_rng(0)
    c = rng.uniform(0, 14, spec.n_ctrl)
    fine = np.linspace(0.0, spec.t_end_s, 63001)
    rows_s, rows_v, rows_a, _ = spec.basis.at(fine)
    v = rows_v @ c
    # trapezoid integral of the speed on a fine grid matches the closed form s = c @ M
    s_num = np.concatenate([[0.0], np.cumsum((v[1:] + v[:-1]) / 2 * np.diff(fine))])
    np.testing.assert_allclose(rows_s @ c, s_num, atol=1e-6)
    np.testing.assert_allclose(c @ spec.basis.M, (rows_s @ c)[::1000], atol=1e-9)
    np.testing.assert_allclose(np.gradient(v, fine)[10:-10], (rows_a @ c)[10:-10], atol=1e-3)


def test_start_control_points_hold_v0_and_a0():
    spec = ProfileSpec()
    rng = np.random.default_rng(1)
    v0, a0 = rng.uniform(0, 14, 50), rng.uniform(-4, 2.5, 50)
    c = rng.uniform(0, 14, (50, spec.n_ctrl))
    c[:, :2] = spec.start_control_points(v0, a0)
    dec = spec.basis.decode(c)
    np.testing.assert_allclose(dec["v_mps"][:, 0], v0, atol=1e-12)
    np.testing.assert_allclose(dec["a_mps2"][:, 0], a0, atol=1e-10)
    np.testing.assert_allclose(dec["s_m"][:, 0], 0.0, atol=1e-12)


def test_finite_differences_and_condition_shapes():
    spec = ProfileSpec()
    s = 0.5 * 2.0 * spec.times() ** 2  # constant 2 m/s^2
    v, a, j = finite_difference_kinematics(s, spec.dt_s)
    assert v.shape == (63,) and a.shape == (62,) and j.shape == (61,)
    np.testing.assert_allclose(a, 2.0, atol=1e-9)
    np.testing.assert_allclose(j, 0.0, atol=1e-6)
    one = np.ones(3)
    cond = build_condition(spec, one, one, one, one, one, 13.89 * one, 100 * one, 100 * one, 13.89 * one)
    assert cond.shape == (3, spec.cond_dim) and cond.dtype == np.float32
    assert np.all(cond[:, 8] == 0)  # no curve


def test_fast_rows_match_cox_de_boor():
    spec = ProfileSpec()
    t = np.concatenate([np.linspace(0.0, spec.t_end_s, 2001), spec.basis.knots, [spec.t_end_s + 1.0, -1.0]])
    rows_s, rows_v = spec.basis.at(t)[:2]
    np.testing.assert_allclose(spec.basis.rows_s(t), rows_s, atol=1e-10)
    np.testing.assert_allclose(spec.basis.rows_v(t), rows_v, atol=1e-10)
