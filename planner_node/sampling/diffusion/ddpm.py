"""DDPM ancestral sampling (Ho et al. 2020), optionally respaced to fewer steps.

With all M steps, ``mean`` is the posterior mean of q(x_{t-1} | x_t, x0_hat) and the variance is
the posterior variance ("fixed_small") or beta_t ("fixed_large", eq. 16 as the seed writes it).
With fewer steps, the betas of the strided chain are 1 - abar_t / abar_prev (respacing).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from planner_node.sampling.diffusion._base import _SchedulerBase
from planner_node.sampling.diffusion.schedule import NoiseSchedule


@dataclass(frozen=True)
class DDPMSchedulerOutput:
    prev_sample: torch.Tensor
    pred_original_sample: torch.Tensor
    mean: torch.Tensor
    beta: float


class DDPMScheduler(_SchedulerBase):
    def __init__(
        self,
        schedule: NoiseSchedule,
        *,
        variance_type: str = "fixed_small",
        clip_sample_range: float | None = None,
    ) -> None:
        if variance_type not in ("fixed_small", "fixed_large"):
            raise ValueError(f"variance_type must be 'fixed_small' or 'fixed_large', got {variance_type!r}")
        self.variance_type = variance_type
        super().__init__(schedule, clip_sample_range=clip_sample_range)

    def variance(self, timestep: int) -> float:
        t = int(timestep)
        prev = self.previous_timestep(t)
        beta = self.step_beta(t)
        if self.variance_type == "fixed_large" and prev >= 0:
            return beta
        return beta * (1.0 - self._abar(prev)) / (1.0 - self._abar(t))

    def step(
        self,
        model_output: torch.Tensor,
        timestep: int,
        sample: torch.Tensor,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
    ) -> DDPMSchedulerOutput:
        """One reverse step from ``timestep``; ``noise`` (same shape) or ``generator`` draws z."""
        t = int(timestep)
        prev = self.previous_timestep(t)
        abar_t, abar_prev = self._abar(t), self._abar(prev)
        beta = 1.0 - abar_t / abar_prev
        x0 = self._pred_x0(model_output, t, sample)
        c0 = abar_prev ** 0.5 * beta / (1.0 - abar_t)
        ct = (1.0 - beta) ** 0.5 * (1.0 - abar_prev) / (1.0 - abar_t)
        mean = c0 * x0 + ct * sample
        if prev < 0:
            return DDPMSchedulerOutput(prev_sample=mean, pred_original_sample=x0, mean=mean, beta=beta)
        if noise is None:
            noise = torch.randn(sample.shape, generator=generator, dtype=sample.dtype)
        prev_sample = mean + self.variance(t) ** 0.5 * noise
        return DDPMSchedulerOutput(prev_sample=prev_sample, pred_original_sample=x0, mean=mean, beta=beta)
