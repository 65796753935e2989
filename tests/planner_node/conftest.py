"""Small priors for fast unit tests (an untrained tiny denoiser: the loop math, not quality)."""

import numpy as np
import pytest
import torch

from planner_node.diffusion.schedule import NoiseSchedule
from planner_node.prior.checkpoint import Prior
from planner_node.prior.model import DenoiserConfig, MlpDenoiser
from planner_node.prior.representation import Normaliser, PriorSpec


@pytest.fixture
def tiny_prior() -> Prior:
    torch.manual_seed(0)
    spec = PriorSpec()
    model = MlpDenoiser(DenoiserConfig(width=32, depth=1, num_train_timesteps=20)).eval()
    for p in model.parameters():
        p.requires_grad_(False)
    h = np.arange(spec.horizon) * spec.dt_s
    mean = np.stack([8.0 * h, np.zeros_like(h)], axis=1).astype(np.float32)
    std = np.stack([0.05 + 4.0 * h, 0.05 + 1.0 * h], axis=1).astype(np.float32)
    return Prior(model=model, normaliser=Normaliser(mean=mean, std=std), spec=spec,
                 schedule=NoiseSchedule(num_train_timesteps=20), train_info={"test": True})
