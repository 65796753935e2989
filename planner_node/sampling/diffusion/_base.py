"""Timestep bookkeeping shared by the schedulers (not a scheduler itself)."""

from __future__ import annotations

import torch

from planner_node.sampling.diffusion.schedule import NoiseSchedule


class _SchedulerBase:
    """Holds the schedule tensors, ``timesteps`` and the forward process."""

    def __init__(self, schedule: NoiseSchedule, *, clip_sample_range: float | None = None) -> None:
        if clip_sample_range is not None and not clip_sample_range > 0:
            raise ValueError(f"clip_sample_range must be positive or None, got {clip_sample_range}")
        self.schedule = schedule
        self.num_train_timesteps = schedule.num_train_timesteps
        self.betas = schedule.betas()
        self.alphas_cumprod = torch.cumprod(1.0 - self.betas, dim=0)
        self.clip_sample_range = clip_sample_range
        self.timesteps: list[int] = []
        self.set_timesteps(self.num_train_timesteps)

    def set_timesteps(
        self, num_inference_steps: int, *, max_timestep: int | None = None, min_timestep: int | None = None
    ) -> None:
        """Descending timesteps. Default "trailing" spacing: starts at M-1 (pure noise), ends near 0.
        With ``max_timestep``/``min_timestep``: evenly spaced from max to min (both included); starting
        below M-1 avoids the first x0 estimate at abar ~ 0, which few-step samplers amplify."""
        m = self.num_train_timesteps
        if not 1 <= num_inference_steps <= m:
            raise ValueError(f"num_inference_steps must be in 1..{m}, got {num_inference_steps}")
        if max_timestep is None and min_timestep is None:
            ratio = m / num_inference_steps
            steps = [round(m - i * ratio) - 1 for i in range(num_inference_steps)]
        else:
            hi = m - 1 if max_timestep is None else int(max_timestep)
            lo = 0 if min_timestep is None else int(min_timestep)
            if not 0 <= lo <= hi <= m - 1:
                raise ValueError(f"need 0 <= min_timestep <= max_timestep <= {m - 1}, got {lo}, {hi}")
            n = num_inference_steps
            steps = [round(hi - i * (hi - lo) / max(1, n - 1)) for i in range(n)]
        self.timesteps = sorted({max(s, 0) for s in steps}, reverse=True)
        self.num_inference_steps = len(self.timesteps)

    def previous_timestep(self, timestep: int) -> int:
        """The next timestep of the sequence after ``timestep`` (-1 after the last one)."""
        i = self.timesteps.index(int(timestep))
        return self.timesteps[i + 1] if i + 1 < len(self.timesteps) else -1

    def _abar(self, t: int) -> float:
        return 1.0 if t < 0 else float(self.alphas_cumprod[t])

    def step_beta(self, timestep: int) -> float:
        """Effective beta of the (possibly strided) step timestep -> previous: 1 - abar_t / abar_prev."""
        return 1.0 - self._abar(int(timestep)) / self._abar(self.previous_timestep(int(timestep)))

    def add_noise(
        self, original: torch.Tensor, noise: torch.Tensor, timestep: int | torch.Tensor
    ) -> torch.Tensor:
        """q(x_t | x_0) of eq. 13: sqrt(abar_t) x0 + sqrt(1 - abar_t) noise (timestep scalar or per row)."""
        abar = self.alphas_cumprod.to(original.dtype)[torch.as_tensor(timestep, dtype=torch.long)]
        while abar.ndim < original.ndim:
            abar = abar.unsqueeze(-1)
        return abar.sqrt() * original + (1.0 - abar).sqrt() * noise

    def _pred_x0(self, eps: torch.Tensor, t: int, sample: torch.Tensor) -> torch.Tensor:
        abar = self._abar(t)
        x0 = (sample - (1.0 - abar) ** 0.5 * eps) / abar ** 0.5
        if self.clip_sample_range is not None:
            x0 = x0.clamp(-self.clip_sample_range, self.clip_sample_range)
        return x0
