"""Scheduler math: schedule, forward process, DDPM/DDIM agreement, timestep bookkeeping."""

import pytest
import torch

from planner_node.sampling.diffusion import DDIMScheduler, DDPMScheduler, NoiseSchedule, make_scheduler


@pytest.fixture
def schedule():
    return NoiseSchedule(num_train_timesteps=50)


def test_schedule_alphas(schedule):
    betas = schedule.betas()
    assert betas.shape == (50,)
    assert torch.all((betas > 0) & (betas < 1))
    abar = schedule.alphas_cumprod()
    assert torch.allclose(abar, torch.cumprod(1 - betas, 0))
    assert torch.all(abar[1:] < abar[:-1])  # strictly decreasing
    assert abar[-1] < 1e-3 < abar[0]
    lin = NoiseSchedule(num_train_timesteps=10, kind="linear").betas()
    assert torch.allclose(lin, torch.linspace(1e-4, 0.02, 10, dtype=torch.float64))


def test_bad_schedule_rejected():
    with pytest.raises(ValueError, match="kind"):
        NoiseSchedule(kind="quadratic")
    with pytest.raises(ValueError, match="unknown scheduler"):
        make_scheduler("euler", NoiseSchedule())


def test_timesteps_trailing(schedule):
    s = DDIMScheduler(schedule)
    s.set_timesteps(5)
    assert s.timesteps == [49, 39, 29, 19, 9]
    assert s.previous_timestep(9) == -1
    s.set_timesteps(50)
    assert s.timesteps == list(range(49, -1, -1))
    with pytest.raises(ValueError):
        s.set_timesteps(0)


def test_add_noise_is_eq13(schedule):
    s = DDPMScheduler(schedule)
    x0 = torch.randn(4, 8, 2)
    noise = torch.randn(4, 8, 2)
    t = 17
    abar = schedule.alphas_cumprod()[t].float()
    expected = abar.sqrt() * x0 + (1 - abar).sqrt() * noise
    assert torch.allclose(s.add_noise(x0, noise, t), expected)
    per_row = s.add_noise(x0, noise, torch.tensor([t, t, 3, 3]))
    assert torch.allclose(per_row[:2], expected[:2])
    assert not torch.allclose(per_row[2:], expected[2:])


def test_ddim_eta1_all_steps_matches_ddpm(schedule):
    """DDIM with eta=1 over all steps has DDPM's posterior mean and variance at every step."""
    ddpm = DDPMScheduler(schedule)
    ddim = DDIMScheduler(schedule, eta=1.0)
    gen = torch.Generator().manual_seed(0)
    for t in ddpm.timesteps:
        x = torch.randn(3, 8, 2, generator=gen)
        eps = torch.randn(3, 8, 2, generator=gen)
        noise = torch.randn(3, 8, 2, generator=gen)
        a = ddpm.step(eps, t, x, noise=noise)
        b = ddim.step(eps, t, x, noise=noise)
        assert torch.allclose(a.mean, b.mean, atol=1e-5), t
        assert torch.allclose(a.pred_original_sample, b.pred_original_sample, atol=1e-5)
        if t > 0:
            assert ddim.sigma(t) ** 2 == pytest.approx(ddpm.variance(t), rel=1e-6)
            assert torch.allclose(a.prev_sample, b.prev_sample, atol=1e-5)


def test_perfect_eps_recovers_x0(schedule):
    """With the true noise as model output, deterministic DDIM lands exactly on x0 in few steps."""
    s = DDIMScheduler(schedule, eta=0.0)
    s.set_timesteps(4)
    gen = torch.Generator().manual_seed(1)
    x0 = torch.randn(2, 8, 2, generator=gen, dtype=torch.float64)
    noise = torch.randn(2, 8, 2, generator=gen, dtype=torch.float64)
    x = s.add_noise(x0, noise, s.timesteps[0])
    for t in s.timesteps:
        abar = float(s.alphas_cumprod[t])
        eps = (x - abar ** 0.5 * x0) / (1 - abar) ** 0.5
        out = s.step(eps, t, x)
        assert torch.allclose(out.pred_original_sample, x0, atol=1e-8)
        x = out.prev_sample
    assert torch.allclose(x, x0, atol=1e-8)


def test_step_beta_and_final_step(schedule):
    s = DDPMScheduler(schedule)
    s.set_timesteps(5)
    abar = schedule.alphas_cumprod()
    assert s.step_beta(49) == pytest.approx(1 - float(abar[49] / abar[39]))
    x = torch.randn(2, 8, 2)
    out = s.step(torch.zeros_like(x), 9, x)
    assert torch.equal(out.prev_sample, out.mean)  # no noise after the last step
    assert s.step_beta(9) == pytest.approx(1 - float(abar[9]))


def test_timesteps_bounded(schedule):
    s = DDPMScheduler(schedule)
    s.set_timesteps(5, max_timestep=44, min_timestep=4)
    assert s.timesteps == [44, 34, 24, 14, 4]
    assert s.previous_timestep(4) == -1
    with pytest.raises(ValueError):
        s.set_timesteps(5, max_timestep=60)
