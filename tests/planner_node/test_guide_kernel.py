"""The compiled guidance step (``planner_node.guide_kernel``) against the torch code it replaced:
the same float32 results to the bit, which is what keeps the planner's samples the same."""

from dataclasses import replace

import numpy as np
import pytest
import torch

from dsip_ros.types import DiskConstraint
from planner_node.guidance import GuidanceTerms
from planner_node.guide_kernel import _disk_sum, _norm2, argmin_last
from planner_node.sampling import SamplerConfig, TrajectorySampler, VehicleQuery

H, P = 64, 48


def _bits(t: torch.Tensor) -> bytes:
    return t.contiguous().numpy().tobytes()


def _scene(n: int, n_disks: int, seed: int) -> tuple[torch.Tensor, GuidanceTerms]:
    """Jittered trajectories along curved lanes (start frame), goals near the lanes' ends, and
    ``n_disks`` disks per row placed on the trajectories (many overlap, several windows)."""
    rng = np.random.default_rng(seed)
    s = np.linspace(-6.0, 100.0, P)
    lanes, xs, goals, disks = [], [], [], []
    for _ in range(n):
        bend = rng.uniform(-0.01, 0.01)
        lane = np.stack([s, bend * np.maximum(s, 0.0) ** 2], axis=1)
        t = np.arange(H) * rng.uniform(0.05, 0.14) * 10
        x = np.stack([t, bend * t ** 2], axis=1) + rng.normal(0.0, 0.4, (H, 2))
        x[0] = 0.0
        lanes.append(lane)
        xs.append(x)
        goals.append(x[-1] + rng.normal(0.0, 2.0, 2))
        rows = []
        for _ in range(n_disks):
            h = int(rng.integers(0, H))
            c = x[h] + rng.normal(0.0, 1.0, 2)
            h0 = float(rng.integers(0, H))
            rho = rng.uniform(0.0, 3.5) * (rng.random() > 0.1)          # a tenth are padding rows
            rows.append([c[0], c[1], rho, h0, h0 + rng.integers(0, 30)])
        disks.append(rows)
    f = torch.float32
    terms = GuidanceTerms(goal_xy=torch.tensor(np.array(goals), dtype=f),
                          lane_xy=torch.tensor(np.array(lanes), dtype=f),
                          disks=None if n_disks == 0 else torch.tensor(np.array(disks), dtype=f))
    return torch.tensor(np.array(xs), dtype=f), terms


@pytest.fixture
def samplers(tiny_prior):
    cfg = SamplerConfig(num_steps=4, warm_steps=2)
    return (TrajectorySampler(tiny_prior, cfg),
            TrajectorySampler(tiny_prior, replace(cfg, compiled_guidance=False)))


@pytest.mark.parametrize("n_disks", [0, 1, 3, 20, 64])
@pytest.mark.parametrize("step,iters", [(0.2, 10), (0.03, 1), (0.37, 6)])
def test_compiled_guidance_is_the_torch_guidance_to_the_bit(samplers, n_disks, step, iters):
    compiled, reference = samplers
    x, terms = _scene(9, n_disks, seed=n_disks * 7 + iters)
    with torch.inference_mode():
        a = compiled._guide(x, terms, step, iters)
        b = reference._guide(x, terms, step, iters)
    assert a.dtype == b.dtype == torch.float32
    assert not torch.equal(a, x)                      # guidance moved the waypoints
    assert _bits(a) == _bits(b)
    assert _bits(x) == _bits(_scene(9, n_disks, seed=n_disks * 7 + iters)[0])   # the input is kept


def test_the_scene_reaches_the_cascaded_disk_sum():
    """Three or more disks pushing one waypoint take the kernel's torch-ordered sum (``_disk_sum``):
    the 64-disk scene above has such waypoints."""
    x, terms = _scene(9, 64, seed=64 * 7 + 10)
    d = terms.disks.numpy()
    xn = x.numpy()
    h = np.arange(H)
    active = (h[None, None] >= d[..., 3:4]) & (h[None, None] <= d[..., 4:5]) & (d[..., 2:3] > 0)
    dist = np.hypot(xn[:, None, :, 0] - d[..., 0:1], xn[:, None, :, 1] - d[..., 1:2])
    inside = active & (dist < d[..., 2:3] + 0.25)
    assert inside.sum(axis=1).max() >= 3


@pytest.mark.parametrize("k", [1, 2, 3, 15, 16, 17, 33, 56, 64, 100, 257])
def test_disk_sum_is_torch_sum_over_the_disks(k):
    g = torch.randn(3, k, H, 2, generator=torch.Generator().manual_seed(k))   # collision_cost's shape
    want = g.sum(1).numpy()
    gn = g.numpy()
    got = np.array([[[_disk_sum(np.ascontiguousarray(gn[b, :, h, c]), k) for c in range(2)]
                     for h in range(H)] for b in range(3)], dtype=np.float32)
    assert got.tobytes() == want.tobytes()


@pytest.mark.parametrize("seed", range(6))
def test_argmin_last_is_torch_argmin(seed):
    """Ties (small integers), NaN (torch takes the first NaN as the smallest), +-inf, one-point rows."""
    rng = np.random.default_rng(seed)
    n, h, p = int(rng.integers(1, 40)), int(rng.integers(1, 70)), int(rng.integers(1, 60)) if seed else 1
    d = rng.integers(-5, 5, size=(n, h, p)).astype(np.float32)
    for value, share in ((np.nan, 0.05 * (seed % 2)), (np.inf, 0.1), (-np.inf, 0.05 * (seed % 3 == 0))):
        d[rng.random((n, h, p)) < share] = value
    got = argmin_last(d)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, torch.from_numpy(d).argmin(dim=2).numpy())


def test_norm2_is_torch_norm():
    v = torch.randn(20000, 2, generator=torch.Generator().manual_seed(1)) * 3
    want = v.norm(dim=-1).numpy()
    vn = v.numpy()
    got = np.array([_norm2(vn[i, 0], vn[i, 1]) for i in range(len(vn))], dtype=np.float32)
    assert got.tobytes() == want.tobytes()


def test_sample_with_disks_and_warm_starts_is_the_same(tiny_prior):
    """The whole sampler: cold and warm rows, collision disks, final guidance."""
    queries = []
    for i in range(6):
        y = 3.5 * i
        path = np.array([[-10.0, y], [60.0, y + 4.0 * (i % 2)], [200.0, y + 20.0 * (i % 2)]])
        warm = None
        if i % 2:
            warm = np.stack([np.arange(H) * 0.8, np.full(H, y)], axis=1)
        disks = tuple(DiskConstraint(center_xy_m=(8.0 + 3 * j, y + 0.5), radius_m=2.5, h_start=5 * j,
                                     h_end=5 * j + 20) for j in range(i))
        queries.append(VehicleQuery(vehicle_id=f"v{i}", start_xy_m=(0.0, y), heading_rad=0.05 * i,
                                    speed_mps=6.0 + i, goal_xy_m=(45.0, y + i), reference_path_xy_m=path,
                                    disks=disks, warm_xy_m=warm))
    cfg = SamplerConfig(num_steps=4, warm_steps=2, samples_per_vehicle=2)
    a = TrajectorySampler(tiny_prior, cfg).sample(queries)
    b = TrajectorySampler(tiny_prior, replace(cfg, compiled_guidance=False)).sample(queries)
    assert a.samples_xy_m.tobytes() == b.samples_xy_m.tobytes()
    assert a.costs.tobytes() == b.costs.tobytes()
