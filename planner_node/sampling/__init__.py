"""The samples: the single-agent speed-profile diffusion prior, smooth and feasible s(t) along a
lane path, and the query's trajectories drawn from it (``trajectories``).

A sample is a vehicle's progress s(t) along its reference path over 6.3 s (64 points at 0.1 s),
decoded exactly from the K velocity control points of a clamped cubic B-spline, conditioned on the
start (v0, a0: inpainted control points), a space-time window (t_w, s_w, v_w), the speed limit and
the next curve's speed cap, optionally guided out of forbidden space-time boxes (CBS constraints).
The raw sample is the executable trajectory: no refinement step. See ``docs/profile-prior.md``.

Modules (pure: no rclpy): ``representation`` (spline decode, bounds, conditioning, normaliser),
``data`` (seeded training profiles), ``model`` (the MLP denoiser), ``checkpoint`` (versioned I/O),
``train`` (``dsip train``), ``sampler`` (:class:`ProfileSampler`), ``bench`` (``dsip bench prior``),
``diffusion`` (the DDPM and DDIM schedulers), ``trajectories`` (the samples placed on the lane,
the verified ones kept between queries).
"""

from planner_node.sampling.checkpoint import (
    ProfileCheckpointError,
    ProfilePrior,
    default_profile_checkpoint_path,
    load_default_profile_prior,
    load_profile_prior,
    save_profile_prior,
)
from planner_node.sampling.sampler import (
    Box,
    CurveCap,
    InvalidProfileQueryError,
    ProfileQuery,
    ProfileSampler,
    ProfileSamplerConfig,
    ProfileSamples,
    Window,
    free_flow_window,
)

__all__ = [
    "Box",
    "CurveCap",
    "InvalidProfileQueryError",
    "ProfileCheckpointError",
    "ProfilePrior",
    "ProfileQuery",
    "ProfileSampler",
    "ProfileSamplerConfig",
    "ProfileSamples",
    "Window",
    "default_profile_checkpoint_path",
    "free_flow_window",
    "load_default_profile_prior",
    "load_profile_prior",
    "save_profile_prior",
]
