"""Diffusion schedulers, one algorithm per module, shaped like diffusers' schedulers.

Every scheduler has ``set_timesteps(n)`` (fills ``timesteps``: descending training-step indices),
``step(model_output, timestep, sample, noise=None) -> <Name>SchedulerOutput`` (frozen: ``prev_sample``,
``pred_original_sample``, ``mean`` = the deterministic part of ``prev_sample`` and ``beta`` = the
variance-like step size beta_{m-1} of eq. 17 used for guidance), ``add_noise(x0, noise, timestep)``
(the forward process, eq. 13) and ``previous_timestep(t)``. Schedulers never call the model; the
sampling loop (``planner_node.sampling.sampler``) calls both.

``make_scheduler(name, schedule)`` builds one by name ("ddpm" or "ddim").
"""

from planner_node.sampling.diffusion.ddim import DDIMScheduler, DDIMSchedulerOutput
from planner_node.sampling.diffusion.ddpm import DDPMScheduler, DDPMSchedulerOutput
from planner_node.sampling.diffusion.schedule import NoiseSchedule, make_scheduler

__all__ = [
    "DDIMScheduler",
    "DDIMSchedulerOutput",
    "DDPMScheduler",
    "DDPMSchedulerOutput",
    "NoiseSchedule",
    "make_scheduler",
]
