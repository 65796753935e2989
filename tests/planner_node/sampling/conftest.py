"""A tiny untrained profile prior (the loop math, not quality) for fast unit tests."""

import pytest
import torch

from planner_node.sampling.checkpoint import ProfilePrior
from planner_node.sampling.data import generate_profiles
from planner_node.sampling.diffusion import NoiseSchedule
from planner_node.sampling.model import ProfileDenoiser, ProfileDenoiserConfig
from planner_node.sampling.representation import ControlNormaliser, ProfileSpec


@pytest.fixture(scope="session")
def tiny_profile_prior() -> ProfilePrior:
    torch.manual_seed(0)
    spec = ProfileSpec()
    model = ProfileDenoiser(ProfileDenoiserConfig(width=32, depth=1, num_train_timesteps=100)).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    normaliser = ControlNormaliser.fit(generate_profiles(2000, 0, spec).ctrl)
    return ProfilePrior(model=model, normaliser=normaliser, spec=spec,
                        schedule=NoiseSchedule(num_train_timesteps=100), train_info={"test": True})
