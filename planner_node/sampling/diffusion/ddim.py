"""DDIM (Song et al. 2021): few-step sampling; ``eta`` = 0 is deterministic, 1 matches DDPM's variance.

x_prev = sqrt(abar_prev) x0_hat + sqrt(1 - abar_prev - sigma^2) eps + sigma z with
sigma = eta * sqrt((1 - abar_prev) / (1 - abar_t)) * sqrt(1 - abar_t / abar_prev).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from planner_node.sampling.diffusion._base import _SchedulerBase
from planner_node.sampling.diffusion.schedule import NoiseSchedule


@dataclass(frozen=True)
class DDIMSchedulerOutput:
    prev_sample: torch.Tensor
    pred_original_sample: torch.Tensor
    mean: torch.Tensor
    beta: float


class DDIMScheduler(_SchedulerBase):
    def __init__(
        self, schedule: NoiseSchedule, *, eta: float = 0.0, clip_sample_range: float | None = None
    ) -> None:
        if not 0.0 <= eta <= 1.0:
            raise ValueError(f"DDIM eta must be in [0, 1], got {eta}")
        self.eta = eta
        super().__init__(schedule, clip_sample_range=clip_sample_range)

    def sigma(self, timestep: int) -> float:
        t = int(timestep)
        prev = self.previous_timestep(t)
        abar_t, abar_prev = self._abar(t), self._abar(prev)
        return self.eta * ((1 - abar_prev) / (1 - abar_t)) ** 0.5 * (1 - abar_t / abar_prev) ** 0.5

    def step(
        self,
        model_output: torch.Tensor,
        timestep: int,
        sample: torch.Tensor,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> DDIMSchedulerOutput:
        t = int(timestep)
        prev = self.previous_timestep(t)
        abar_t, abar_prev = self._abar(t), self._abar(prev)
        x0 = self._pred_x0(model_output, t, sample)
        if self.clip_sample_range is not None:  # re-derive eps so that x0 and eps stay consistent
            model_output = (sample - abar_t ** 0.5 * x0) / (1 - abar_t) ** 0.5
        sigma = self.sigma(t)
        mean = abar_prev ** 0.5 * x0 + max(1 - abar_prev - sigma ** 2, 0.0) ** 0.5 * model_output
        beta = 1.0 - abar_t / abar_prev
        if sigma == 0.0 or prev < 0:
            return DDIMSchedulerOutput(prev_sample=mean, pred_original_sample=x0, mean=mean, beta=beta)
        if noise is None:
            noise = torch.randn(sample.shape, generator=generator, dtype=sample.dtype)
        return DDIMSchedulerOutput(
            prev_sample=mean + sigma * noise, pred_original_sample=x0, mean=mean, beta=beta
        )
