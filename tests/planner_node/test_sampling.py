"""The sampling loop: validation naming the vehicle, isolation, determinism, frames, warm start."""

import math
from dataclasses import replace

import numpy as np
import pytest

from dsip_ros.types import DiskConstraint, Trajectory
from planner_node.sampling import (
    InvalidQueryError,
    SamplerConfig,
    TrajectorySampler,
    VehicleQuery,
    find_invalid,
    pack_disks,
    shift_plan,
)


def straight_query(vid: str, y: float = 0.0, speed: float = 8.0, goal_x: float = 45.0) -> VehicleQuery:
    path = np.array([[-10.0, y], [200.0, y]])
    return VehicleQuery(vehicle_id=vid, start_xy_m=(0.0, y), heading_rad=0.0, speed_mps=speed,
                        goal_xy_m=(goal_x, y), reference_path_xy_m=path)


@pytest.fixture
def sampler(tiny_prior):
    return TrajectorySampler(tiny_prior, SamplerConfig(num_steps=4, warm_steps=2, samples_per_vehicle=2))


@pytest.mark.parametrize("field,value,match", [
    ("start_xy_m", (math.nan, 0.0), "start"),
    ("heading_rad", math.inf, "heading"),
    ("speed_mps", math.nan, "speed"),
    ("goal_xy_m", (1.0, math.inf), "goal"),
    ("reference_path_xy_m", np.array([[0.0, 0.0], [math.nan, 1.0]]), "reference path"),
    ("reference_path_xy_m", np.array([[3.0, 1.0], [3.0, 1.0]]), "zero length"),        # same shapes
    ("reference_path_xy_m", np.array([[3.0, 1.0], [3.0, 1.0], [3.0, 1.0]]), "zero length"),
    ("reference_path_xy_m", np.array([[0.0, 0.0], [1.0, 0.0], [math.inf, 0.0]]), "reference path"),
    ("warm_xy_m", np.full((64, 2), math.nan), "warm start"),
])
def test_nan_rejected_naming_vehicle(sampler, field, value, match):
    queries = [straight_query("a"), replace(straight_query("bad-7"), **{field: value}), straight_query("c")]
    with pytest.raises(InvalidQueryError, match=match) as err:
        sampler.sample(queries)
    assert err.value.vehicle_id == "bad-7" and err.value.index == 1
    assert "'bad-7'" in str(err.value)
    assert [e.vehicle_id for e in find_invalid(queries, 64)] == ["bad-7"]


def test_nan_disk_rejected(sampler):
    queries = [straight_query("a"), straight_query("b")]
    disks = pack_disks([[DiskConstraint((20.0, 0.0), 2.0, 10, 20)], []])
    disks[1, 0] = [np.nan, 0.0, 2.0, 0, 5]
    with pytest.raises(InvalidQueryError, match="disk") as err:
        sampler.sample(queries, disks=disks)
    assert err.value.vehicle_id == "b" and err.value.index == 1
    disks[0, 0, 2] = np.inf           # two bad rows: the first is named
    with pytest.raises(InvalidQueryError, match="disk") as err:
        sampler.sample(queries, disks=disks)
    assert err.value.vehicle_id == "a" and err.value.index == 0
    with pytest.raises(ValueError, match="disks must be"):
        sampler.sample(queries, disks=np.zeros((3, 1, 5)))


def test_vehicles_do_not_influence_each_other(sampler):
    """Changing vehicle 1's goal, speed and disks leaves vehicle 0's samples unchanged."""
    a = sampler.sample([straight_query("v0"), straight_query("v1", y=10.0)])
    other = replace(straight_query("v1", y=10.0, speed=2.0, goal_x=10.0),
                    disks=(DiskConstraint((5.0, 10.0), 3.0, 0, 63),))
    b = sampler.sample([straight_query("v0"), other])
    np.testing.assert_allclose(a.samples_xy_m[0], b.samples_xy_m[0], atol=1e-5)
    assert not np.allclose(a.samples_xy_m[1], b.samples_xy_m[1], atol=1e-3)


def test_deterministic_with_seed(tiny_prior):
    q = [straight_query("v0"), straight_query("v1", y=5.0)]
    r1 = TrajectorySampler(tiny_prior, SamplerConfig(seed=3)).sample(q)
    r2 = TrajectorySampler(tiny_prior, SamplerConfig(seed=3)).sample(q)
    r3 = TrajectorySampler(tiny_prior, SamplerConfig(seed=4)).sample(q)
    np.testing.assert_array_equal(r1.samples_xy_m, r2.samples_xy_m)
    assert not np.allclose(r1.samples_xy_m, r3.samples_xy_m)


def test_output_world_frame_and_invariance(sampler):
    """Rotating + translating a whole query rotates + translates its samples (start frame inside)."""
    q = straight_query("v0")
    r = sampler.sample([q])
    assert r.samples_xy_m.shape == (1, 2, 64, 2)
    np.testing.assert_allclose(r.samples_xy_m[0, :, 0], [[0.0, 0.0]] * 2, atol=1e-6)
    th, off = 1.1, np.array([100.0, -40.0])
    rot = np.array([[math.cos(th), -math.sin(th)], [math.sin(th), math.cos(th)]])

    def tf(p):
        return np.asarray(p) @ rot.T + off

    q2 = VehicleQuery("v0", tuple(tf(q.start_xy_m)), th, q.speed_mps, tuple(tf(q.goal_xy_m)),
                      tf(q.reference_path_xy_m))
    r2 = sampler.sample([q2])
    np.testing.assert_allclose(r2.samples_xy_m[0], tf(r.samples_xy_m[0]), atol=1e-3)
    assert r.best_xy_m.shape == (1, 64, 2)


def test_warm_start_and_shift_plan(sampler):
    prev = Trajectory("v0", 1, start_time_s=10.0, time_step_s=0.1,
                      points_xy_m=np.stack([np.arange(64) * 0.8, np.zeros(64)], axis=1), valid_until_s=16.3)
    warm = shift_plan(prev, now_s=10.4, horizon=64, dt_s=0.1)
    np.testing.assert_allclose(warm[0], [3.2, 0.0])
    np.testing.assert_allclose(warm[-1], [(63 + 4) * 0.8, 0.0])  # extrapolated past the end
    q_cold = straight_query("cold")
    q_warm = replace(straight_query("warm", y=0.0), start_xy_m=(3.2, 0.0), warm_xy_m=warm)
    r = sampler.sample([q_cold, q_warm])
    assert list(r.warm) == [False, True]
    np.testing.assert_allclose(r.samples_xy_m[1, :, 0], [[3.2, 0.0]] * 2, atol=1e-6)


def test_ddpm_and_guidance_only_configs(tiny_prior):
    q = [straight_query("v0")]
    ddpm = TrajectorySampler(tiny_prior, SamplerConfig(scheduler="ddpm", num_steps=20)).sample(q)
    assert np.all(np.isfinite(ddpm.samples_xy_m))
    g_cfg = SamplerConfig(use_prior=False, guidance_only_iters=200, speed_limit_mps=None)
    g = TrajectorySampler(tiny_prior, g_cfg).sample(q)
    # the costs alone pull every waypoint onto the lane (y = 0) and the last one towards the goal
    assert np.abs(g.best_xy_m[:, :, 1]).max() < 0.5
    assert abs(g.best_xy_m[0, -1, 0] - 45.0) < 2.0
    with pytest.raises(ValueError, match="scheduler"):
        SamplerConfig(scheduler="euler")
    with pytest.raises(ValueError, match="warm_steps"):
        SamplerConfig(num_steps=2, warm_steps=3)
    with pytest.raises(ValueError, match="warm_final_guide_iters"):
        SamplerConfig(warm_final_guide_iters=-1)


def test_progress_goal():
    from planner_node.sampling import progress_goal

    path = np.array([[0.0, 0.0], [300.0, 0.0]])
    assert progress_goal(path, (10.0, 0.5), 10.0, 6.3, target_speed_mps=10.0) == pytest.approx((73.0, 0.0))
    # 13.89 -> 0 at 3 m/s^2 stops after 4.63 s, 32.2 m
    gx, _ = progress_goal(path, (0.0, 0.0), 13.89, 6.3, target_speed_mps=0.0)
    assert gx == pytest.approx(13.89 ** 2 / 6.0, rel=1e-6)


def test_limit_speed_projection():
    import torch

    from planner_node.sampling import limit_speed

    x = torch.zeros(1, 5, 2)
    x[0, :, 0] = torch.tensor([0.0, 1.0, 3.0, 4.0, 7.0])
    y = limit_speed(x, 1.5)
    steps = (y[0, 1:] - y[0, :-1]).norm(dim=-1)
    assert torch.all(steps <= 1.5 + 1e-6)
    assert torch.allclose(y[0, :, 0], torch.tensor([0.0, 1.0, 2.5, 3.5, 5.0]))
    assert torch.equal(limit_speed(y, 1.5), y)  # idempotent where nothing exceeds the limit


def test_costs_are_eq12_of_the_samples_and_choose_the_best(sampler, tiny_prior):
    """The costs, computed when read, are eq. 12 (+1e6 a violated disk) of the returned samples;
    with one sample per vehicle the best is that one, and its costs can still be read."""
    import torch

    from planner_node.guidance import disk_violations, total_cost
    from planner_node.sampling import _prepare

    disk = DiskConstraint(center_xy_m=(12.0, 0.5), radius_m=2.0, h_start=10, h_end=40)
    queries = [straight_query("a"), replace(straight_query("b", y=3.5), disks=(disk,))]
    r = sampler.sample(queries)
    prep = _prepare(tiny_prior, queries, pack_disks([q.disks for q in queries]), sampler.config)
    terms = prep.terms.select(torch.arange(2).repeat_interleave(2))
    local = torch.from_numpy(r.samples_xy_m - np.asarray([q.start_xy_m for q in queries])[:, None, None])
    local = local.reshape(4, 64, 2).float()      # headings are 0: the start frame is a shift
    want, _ = total_cost(local, terms, sampler.config.weights, lane_mode=sampler.config.lane_mode)
    want = want + 1e6 * disk_violations(local, terms.disks).to(want.dtype)
    np.testing.assert_allclose(r.costs, want.reshape(2, 2).numpy(), rtol=1e-4, atol=1e-3)
    np.testing.assert_array_equal(r.best_index, np.argmin(r.costs, axis=1))
    one = TrajectorySampler(tiny_prior, replace(sampler.config, samples_per_vehicle=1)).sample(queries)
    np.testing.assert_array_equal(one.best_index, [0, 0])
    np.testing.assert_array_equal(one.best_xy_m, one.samples_xy_m[:, 0])
    assert one.costs.shape == (2, 1) and np.all(np.isfinite(one.costs))
