"""Analytic guidance gradients (eq. 12 terms) against central finite differences."""

import pytest
import torch

from planner_node.guidance import (
    GuidanceTerms,
    GuidanceWeights,
    collision_cost,
    disk_violations,
    goal_cost,
    lane_cost,
    nearest_vertex,
    smooth_cost,
    total_cost,
    track_nearest_vertex,
)


def finite_diff(fn, x, eps=1e-6):
    g = torch.zeros_like(x)
    flat = x.reshape(-1)
    gf = g.reshape(-1)
    for i in range(flat.numel()):
        old = flat[i].item()
        flat[i] = old + eps
        up = fn(x).sum().item()
        flat[i] = old - eps
        down = fn(x).sum().item()
        flat[i] = old
        gf[i] = (up - down) / (2 * eps)
    return g


@pytest.fixture
def x():
    gen = torch.Generator().manual_seed(0)
    base = torch.stack([torch.linspace(0, 20, 9), torch.zeros(9)], dim=1)
    return (base[None] + 0.7 * torch.randn(3, 9, 2, generator=gen)).double()


def lane_points():
    s = torch.linspace(-5, 30, 15, dtype=torch.float64)
    curve = torch.stack([s, 0.02 * s ** 2], dim=1)
    return curve[None].repeat(3, 1, 1)


@pytest.mark.parametrize("mode", ["segments", "points"])
def test_lane_gradient(x, mode):
    lane = lane_points()
    cost, grad = lane_cost(x, lane, mode)
    assert cost.shape == (3,)
    assert torch.allclose(grad, finite_diff(lambda y: lane_cost(y, lane, mode)[0], x), atol=1e-4)


def test_lane_cost_zero_on_the_lane():
    lane = lane_points()
    on = lane[:, 2:11:1].clone()
    cost, _ = lane_cost(on, lane, "segments")
    assert torch.allclose(cost, torch.zeros(3, dtype=torch.float64), atol=1e-12)
    mid = 0.5 * (lane[:, 3:5] + lane[:, 4:6])  # midpoints: on segments, not on points
    assert lane_cost(mid, lane, "segments")[0].max() < 1e-3
    assert lane_cost(mid, lane, "points")[0].min() > 1e-2


def test_goal_smooth_collision_gradients(x):
    goal = torch.tensor([[20.0, 1.0], [18.0, -2.0], [25.0, 0.0]], dtype=torch.float64)
    mask = torch.tensor([1.0, 0.0, 1.0], dtype=torch.float64)
    _, g = goal_cost(x, goal, mask)
    assert torch.allclose(g, finite_diff(lambda y: goal_cost(y, goal, mask)[0], x), atol=1e-5)
    assert torch.all(g[1] == 0)
    _, g = smooth_cost(x)
    assert torch.allclose(g, finite_diff(lambda y: smooth_cost(y)[0], x), atol=1e-4)
    disks = torch.tensor([
        [[10.0, 0.5, 4.0, 2, 6], [0.0, 0.0, 0.0, 0, 8]],   # second row is padding
        [[5.0, 0.0, 3.0, 0, 8], [15.0, 1.0, 2.5, 5, 7]],
        [[50.0, 50.0, 1.0, 0, 8], [10.0, 0.0, 3.0, 4, 4]],
    ], dtype=torch.float64)
    cost, g = collision_cost(x, disks)
    assert cost[0] > 0
    assert torch.allclose(g, finite_diff(lambda y: collision_cost(y, disks)[0], x), atol=1e-4)


def test_collision_respects_time_window():
    x = torch.zeros(1, 10, 2, dtype=torch.float64)
    x[0, :, 0] = torch.arange(10.0)
    disk = torch.tensor([[[5.0, 0.0, 1.5, 7, 9]]], dtype=torch.float64)  # active after passing x=5
    cost, grad = collision_cost(x, disk)
    assert cost.item() == 0.0 and torch.all(grad == 0)
    assert disk_violations(x, disk).item() == 0
    disk[0, 0, 3] = 4.0
    assert collision_cost(x, disk)[0].item() > 0
    assert disk_violations(x, disk).item() == 3  # waypoints 4, 5, 6 are within 1.5 m of (5, 0)


def test_total_cost_is_weighted_sum(x):
    lane = lane_points()
    goal = x[:, -1] + 1.0
    terms = GuidanceTerms(goal_xy=goal, lane_xy=lane)
    w = GuidanceWeights(goal=2.0, lane=0.5, smooth=0.1, collision=0.0)
    cost, grad = total_cost(x, terms, w)
    expected = 2.0 * goal_cost(x, goal)[0] + 0.5 * lane_cost(x, lane)[0] + 0.1 * smooth_cost(x)[0]
    assert torch.allclose(cost, expected)
    assert torch.allclose(grad, finite_diff(lambda y: total_cost(y, terms, w)[0], x), atol=1e-4)
    with pytest.raises(ValueError, match="lane"):
        GuidanceWeights(lane=float("nan"))


def test_tracked_nearest_vertex_follows_small_moves_like_the_full_search(x):
    lane = lane_points()
    k = nearest_vertex(x, lane)
    gen = torch.Generator().manual_seed(1)
    moved = x.clone()
    for _ in range(5):   # moves below the lane-point spacing (2.5 m) per call, as in the guidance
        moved = moved + 0.8 * torch.randn(moved.shape, generator=gen, dtype=moved.dtype)
        k = track_nearest_vertex(moved, lane, k, window=2)
        assert torch.equal(k, nearest_vertex(moved, lane))
    c_full, g_full = lane_cost(moved, lane)
    c_k, g_k = lane_cost(moved, lane, k=k)
    assert torch.equal(c_full, c_k) and torch.equal(g_full, g_k)
