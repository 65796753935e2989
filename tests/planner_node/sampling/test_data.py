"""Every generated training profile is feasible, and the conditioning is read from the profile."""

import numpy as np
import pytest

from planner_node.sampling.data import KINDS, generate_profiles
from planner_node.sampling.representation import ProfileSpec, finite_difference_kinematics


@pytest.mark.parametrize("seed", [0, 1, 7, 123])
def test_all_profiles_within_bounds(seed):
    spec = ProfileSpec()
    data = generate_profiles(6000, seed, spec)
    assert len(data) == 6000
    dec = spec.basis.decode(data.ctrl)
    v, a, j = finite_difference_kinematics(dec["s_m"], spec.dt_s)
    assert v.min() >= -1e-6 and dec["v_mps"].min() >= -1e-6
    assert np.all(v <= data.v_max[:, None] + 0.1)
    assert a.min() >= -4.5 and a.max() <= 2.6
    assert np.abs(j).max() <= 10.0
    assert np.all(np.diff(dec["s_m"], axis=1) >= -1e-9)
    assert set(np.unique(data.kind)) == set(range(len(KINDS)))


def test_self_consistent_conditioning_and_determinism():
    spec = ProfileSpec()
    data = generate_profiles(3000, 5, spec)
    rows_s, rows_v = spec.basis.rows_s(data.t_w), spec.basis.rows_v(data.t_w)
    ctrl = data.ctrl.astype(np.float64)
    np.testing.assert_allclose((ctrl * rows_s).sum(1), data.s_w, atol=1e-3)
    np.testing.assert_allclose((ctrl * rows_v).sum(1), data.v_w, atol=1e-4)
    np.testing.assert_allclose(ctrl[:, 0], data.v0, atol=1e-5)
    assert np.all((data.t_w > 0) & (data.t_w <= spec.t_end_s + 1e-9))
    # stops wait at their stop point: the window at 6.3 s has v_w = 0
    stop = (data.kind == KINDS.index("stop")) & (data.t_w == spec.t_end_s)
    assert stop.any() and np.allclose(data.v_w[stop], 0.0, atol=1e-3)
    # curves: no speed above the cap inside the curve
    dec = spec.basis.decode(data.ctrl)
    inside = (dec["s_m"] >= data.s_c0[:, None]) & (dec["s_m"] <= data.s_c1[:, None])
    assert np.all(np.where(inside, dec["v_mps"] - data.v_c[:, None], -1.0) <= 1e-4)
    again = generate_profiles(3000, 5, spec)
    assert np.array_equal(again.ctrl, data.ctrl) and np.array_equal(again.t_w, data.t_w)
    assert not np.array_equal(generate_profiles(3000, 6, spec).ctrl, data.ctrl)
