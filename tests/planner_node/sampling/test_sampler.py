"""The sampler: shapes, inpainting, determinism, box guidance and input errors."""

import math

import numpy as np
import pytest

from planner_node.sampling import load_default_profile_prior
from planner_node.sampling.sampler import (
    Box,
    CurveCap,
    InvalidProfileQueryError,
    ProfileQuery,
    ProfileSampler,
    ProfileSamplerConfig,
    Window,
    free_flow_window,
)


def _queries():
    return [
        ProfileQuery(0.0, 0.0, free_flow_window(0.0)),
        ProfileQuery(10.0, 0.5, Window(6.3, 63.0, 10.0)),
        ProfileQuery(12.0, -1.0, Window(6.3, 30.0, 0.0)),                          # stop at 30 m
        ProfileQuery(8.0, 0.0, Window(4.0, 25.0, 4.0), 13.89, CurveCap(30.0, 45.0, 6.0)),
    ]


def test_shapes_inpainting_and_determinism(tiny_profile_prior):
    cfg = ProfileSamplerConfig(num_steps=4, samples_per_query=3, seed=7)
    qs = _queries()
    a = ProfileSampler(tiny_profile_prior, cfg).sample(qs)
    b = ProfileSampler(tiny_profile_prior, cfg).sample(qs)
    c = ProfileSampler(tiny_profile_prior, ProfileSamplerConfig(num_steps=4, samples_per_query=3,
                                                                seed=8)).sample(qs)
    assert a.s_m.shape == (4, 3, 64) and a.control_points.shape == (4, 3, 16)
    assert a.window_error.shape == (4, 3, 2) and a.best.shape == (4,)
    assert np.array_equal(a.s_m, b.s_m) and not np.array_equal(a.s_m, c.s_m)
    v0 = np.array([q.v0_mps for q in qs])
    a0 = np.array([q.a0_mps2 for q in qs])
    np.testing.assert_allclose(a.v_mps[:, :, 0], v0[:, None] * np.ones(3), atol=1e-5)
    np.testing.assert_allclose(a.a_mps2[:, :, 0], a0[:, None] * np.ones(3), atol=1e-4)
    np.testing.assert_allclose(a.s_m[:, :, 0], 0.0, atol=1e-9)
    assert (a.v_mps >= -1e-9).all()  # the clamp to the data range keeps v >= 0
    assert a.best_s_m.shape == (4, 64)


def test_ddpm_is_deterministic_too(tiny_profile_prior):
    cfg = ProfileSamplerConfig(num_steps=4, scheduler="ddpm", samples_per_query=2, seed=1)
    qs = _queries()
    a = ProfileSampler(tiny_profile_prior, cfg).sample(qs)
    b = ProfileSampler(tiny_profile_prior, cfg).sample(qs)
    assert np.array_equal(a.control_points, b.control_points)


def test_guidance_moves_a_sample_out_of_a_box():
    prior = load_default_profile_prior()
    # cruising at 10 m/s: without guidance the vehicle is between 18 and 28 m during [1, 2] s
    free = ProfileQuery(10.0, 0.0, Window(6.3, 63.0, 10.0))
    box = Box(1.0, 2.0, 18.0, 28.0)
    boxed = ProfileQuery(10.0, 0.0, Window(6.3, 63.0, 10.0), boxes=(box,))
    unguided = ProfileSampler(prior, ProfileSamplerConfig(guide_last_steps=0)).sample([boxed])
    assert unguided.box_violation[0, 0]
    res = ProfileSampler(prior).sample([free, boxed])
    t = res.t_s
    in_time = (t >= 1.0) & (t <= 2.0)
    s_free, s_boxed = res.s_m[0, 0], res.s_m[1, 0]
    assert np.any((s_free[in_time] >= 18.0) & (s_free[in_time] <= 28.0))  # the free plan runs through
    assert not res.box_violation[1, 0]
    assert np.all(s_boxed[in_time] < 18.0)  # the guided one yields: below the box during its time
    assert res.valid_raw[1, 0]


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (ProfileQuery(math.nan, 0.0, Window(6.3, 60.0, 10.0)), "NaN"),
        (ProfileQuery(5.0, 0.0, Window(6.3, math.inf, 10.0)), "NaN or inf"),
        (ProfileQuery(-1.0, 0.0, Window(6.3, 60.0, 10.0)), "negative start speed"),
        (ProfileQuery(5.0, 0.0, Window(7.0, 60.0, 10.0)), "outside the horizon"),
        (ProfileQuery(5.0, 0.0, Window(0.0, 0.0, 5.0)), "outside the horizon"),
        (ProfileQuery(5.0, 0.0, Window(6.3, 60.0, -2.0)), "negative window speed"),
        (ProfileQuery(5.0, 0.0, Window(6.3, 60.0, 5.0), boxes=(Box(2.0, 1.0, 10.0, 20.0),)), "box"),
        (ProfileQuery(5.0, 0.0, Window(6.3, 60.0, 5.0), boxes=((1.0, 2.0, 3.0),)), "box"),
        (ProfileQuery(5.0, 0.0, (6.3, 60.0)), "window"),
        (ProfileQuery(5.0, 0.0, Window(6.3, 60.0, 5.0), curve=CurveCap(20.0, 10.0, 5.0)), "curve"),
    ],
)
def test_bad_input_names_the_query(tiny_profile_prior, bad, match):
    sampler = ProfileSampler(tiny_profile_prior, ProfileSamplerConfig(num_steps=2))
    good = ProfileQuery(5.0, 0.0, Window(6.3, 40.0, 8.0))
    with pytest.raises(InvalidProfileQueryError, match=match) as err:
        sampler.sample([good, good, bad])
    assert err.value.index == 2 and "query 2" in str(err.value)
    assert isinstance(err.value, ValueError)


def test_guidance_leaves_rows_without_boxes_alone(tiny_profile_prior):
    free = ProfileQuery(10.0, 0.0, Window(6.3, 63.0, 10.0))
    boxed = ProfileQuery(10.0, 0.0, Window(6.3, 63.0, 10.0), boxes=(Box(1.0, 2.0, 18.0, 28.0),))
    cfg = ProfileSamplerConfig(samples_per_query=2)
    guided = ProfileSampler(tiny_profile_prior, cfg).sample([free, boxed, free])
    plain_cfg = ProfileSamplerConfig(samples_per_query=2, guide_last_steps=0)
    plain = ProfileSampler(tiny_profile_prior, plain_cfg).sample([free, boxed, free])
    assert np.array_equal(guided.s_m[[0, 2]], plain.s_m[[0, 2]])
    assert not np.array_equal(guided.s_m[1], plain.s_m[1])
