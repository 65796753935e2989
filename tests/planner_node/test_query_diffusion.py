"""The real low-level adapter over helper C's sampler, with a small untrained prior (fast, no checkpoint)."""

import functools

import numpy as np
import pytest

torch = pytest.importorskip("torch")


from planner_node.config import PlannerConfig  # noqa: E402
from planner_node.lowlevel import DiffusionLowLevelPlanner, PlanningBatch, pad_disks  # noqa: E402
from planner_node.query import Planner  # noqa: E402
from tests.planner_node.planner_doubles import crossing_map, snapshot, south, west  # noqa: E402

# the stop-line reservations and phases of the dsip-phases variant, which these tests exercise
PhasesConfig = functools.partial(PlannerConfig, coordination="phases")


def _sampler(use_prior=True):
    from planner_node.diffusion.schedule import NoiseSchedule
    from planner_node.prior.checkpoint import Prior
    from planner_node.prior.model import DenoiserConfig, MlpDenoiser
    from planner_node.prior.representation import Normaliser, PriorSpec
    from planner_node.sampling import SamplerConfig, TrajectorySampler

    torch.manual_seed(0)
    spec = PriorSpec()
    cfg = DenoiserConfig(horizon=spec.horizon, cond_dim=spec.cond_dim, width=32, depth=1)
    model = MlpDenoiser(cfg).eval()
    tt = np.arange(spec.horizon) * spec.dt_s
    mean = np.stack([10.0 * tt, 0 * tt], axis=1).astype(np.float32)
    norm = Normaliser(mean=mean, std=np.full_like(mean, 1.0))
    prior = Prior(model=model, normaliser=norm, spec=spec, schedule=NoiseSchedule())
    return TrajectorySampler(prior, SamplerConfig(use_prior=use_prior, num_steps=3, warm_steps=1, seed=0))


def _batch(n_rows=2, nan_row=None):
    start = np.array([[-30.0, -1.6], [1.6, -32.0]])[:n_rows]
    head = np.array([0.0, np.pi / 2])[:n_rows]
    if nan_row is not None:
        start = start.copy()
        head = head.copy()
        head[nan_row] = np.nan
    ref = np.stack([s + np.outer(np.arange(64) * 2.0, [np.cos(h), np.sin(h)]) for s, h in
                    zip(start, np.nan_to_num(head), strict=True)])
    disks, mask = pad_disks([np.zeros((0, 5))] * n_rows, 4)
    return PlanningBatch(
        vehicle_ids=tuple(f"v{i}" for i in range(n_rows)), start_xy_m=start, start_heading_rad=head,
        start_speed_mps=np.full(n_rows, 10.0), goal_xy_m=ref[:, 30], reference_xy_m=ref, disks=disks,
        disk_mask=mask, num_points=64, time_step_s=0.1, speed_limit_mps=np.full(n_rows, 13.89), seed=3,
    )


@pytest.mark.parametrize("use_prior", [True, False])
def test_adapter_returns_world_trajectories_from_the_start(use_prior):
    ll = DiffusionLowLevelPlanner(_sampler(use_prior))
    batch = _batch()
    out = ll.plan(batch)
    assert out.shape == (2, 64, 2)
    assert np.isfinite(out).all()
    assert np.allclose(out[:, 0], batch.start_xy_m, atol=1e-4)
    # guidance pulls towards the goal ahead along the heading, not behind
    assert out[0, -1, 0] > -30.0 and out[1, -1, 1] > -32.0


def test_adapter_isolates_an_invalid_row():
    ll = DiffusionLowLevelPlanner(_sampler())
    out = ll.plan(_batch(nan_row=1))
    assert np.isnan(out[1]).all()
    assert np.isfinite(out[0]).all()
    # the valid row is planned as it would be alone; a batch of invalid rows only is all NaN
    assert np.array_equal(out[0], ll.plan(_batch(n_rows=1))[0])
    assert np.isnan(ll.plan(_batch(n_rows=1, nan_row=0))).all()


def test_planner_with_the_diffusion_adapter_yields_a_verified_plan():
    p = Planner(PhasesConfig(cbs_budget_s=0.5), DiffusionLowLevelPlanner(_sampler()))
    p.set_map(crossing_map())
    out = p.plan(snapshot(west("a", -30.0), south("b", -32.0)))
    assert len(out.plan.trajectories) == 2
    assert out.report.verified_conflicts == 0
    assert out.report.low_level_calls >= 1
