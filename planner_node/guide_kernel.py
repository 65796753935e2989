"""One guidance iteration of the sampler in one compiled call (numba, float32, no ROS).

``TrajectorySampler._guide`` takes ``iters`` explicit gradient steps on the goal, lane and
collision costs of eq. 12 (``planner_node.guidance``), each followed by the exact step on the
smoothness cost. Written with torch, one explicit step is about forty array operations on
(N, 64, 2) tensors (and (N, K, 64, 2) ones with CBS's disks), and their per-call cost, not
arithmetic, was most of the root sample's time (8-lane MaxD: about 70 ms of guidance per query).
:func:`guide_step` does the explicit step, the lane-point tracking before it and the clipping
after it in one loop over the waypoints. The smoothness step (a matrix product) stays in torch.

The arithmetic is torch's, in the same order and in float32, so the samples are the same to the
bit (``tests/planner_node/test_guide_kernel.py`` checks it against the torch code, which stays as
the reference and for the ``"points"`` lane mode and goal masks):

- a 2-vector's norm is ``sqrt(fma(y, y, x * x))``: what torch's ``norm(dim=-1)`` computes on this
  CPU (checked on 2 million random pairs; the plain ``sqrt(x * x + y * y)`` differs in the last bit
  for 8 % of them);
- the collision gradient's sum over the disks follows torch's cascade for a reduction over a
  middle dimension (blocks of 16 rows summed into up to four levels: ``_disk_sum``); torch takes
  that path when the horizon is a multiple of 16 (checked for 16, 32, 64 and 128; not for 63 or
  100), so the sampler uses this kernel only then (``COMPILED_HORIZON_MULTIPLE``; the shipped
  prior has 64 points);
- ``a / b`` with a Python number ``a`` is torch's ``b.reciprocal() * a``; Python numbers are cast
  to float32 before they meet a tensor; numba emits no fused multiply-add of its own.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numba.core import types
from numba.extending import intrinsic

COMPILED_HORIZON_MULTIPLE = 16   # horizons for which the kernel's disk sum is torch's (see above)


@intrinsic
def _fma32(typingctx, a, b, c):
    """``a * b + c`` rounded once (float32), as torch's vectorised norm does."""
    sig = types.float32(types.float32, types.float32, types.float32)

    def codegen(context, builder, signature, args):
        return builder.fma(args[0], args[1], args[2])

    return sig, codegen


@njit(cache=True)
def _norm2(x, y):
    return np.sqrt(_fma32(y, y, x * x))


@njit(cache=True)
def _foot(px, py, ax, ay, bx, by, eps):
    """``guidance._foot``: the nearest point of segment a-b to p and its squared distance."""
    sx = bx - ax
    sy = by - ay
    rx = px - ax
    ry = py - ay
    den = sx * sx + sy * sy
    if den < eps:
        den = eps
    u = (rx * sx + ry * sy) / den
    u = min(max(u, np.float32(0.0)), np.float32(1.0))
    fx = ax + u * sx
    fy = ay + u * sy
    dx = px - fx
    dy = py - fy
    return fx, fy, dx * dx + dy * dy


@njit(cache=True)
def _disk_sum(terms, n_disks):
    """Sum of ``terms[:n_disks]`` in the order of torch's ``sum(dim=1)`` over (N, K, H, 2)."""
    # level_power = max(4, ceil(log2 K) // 4); rows summed in blocks of 2 ** level_power
    log2 = 0
    while (1 << log2) < n_disks:
        log2 += 1
    power = max(4, log2 // 4)
    block = 1 << power
    mask = block - 1
    acc = np.zeros(4, dtype=np.float32)
    i = 0
    while i + block <= n_disks:
        for _ in range(block):
            acc[0] = acc[0] + terms[i]
            i += 1
        for level in range(1, 4):
            acc[level] = acc[level] + acc[level - 1]
            acc[level - 1] = np.float32(0.0)
            if (i >> (power * level)) & mask:
                break
    while i < n_disks:
        acc[0] = acc[0] + terms[i]
        i += 1
    total = acc[0]
    for level in range(1, 4):
        total = total + acc[level]
    return total


@njit(cache=True)
def guide_step(x, goal, lane, k, track, disks, use_disks, w_goal, w_lane, w_col, step, max_step):
    """One explicit guidance step, in place on ``x`` (N, H, 2) float32 and ``k`` (N, H) int64.

    Does what ``TrajectorySampler._guide``'s loop body did before its smoothness step, with
    ``lane_mode="segments"`` and no goal mask: when ``track``, ``k`` becomes
    ``guidance.track_nearest_vertex(x, lane, k, window=2)``; then ``g`` = the weighted gradient of
    ``guidance.total_cost`` (goal (N, 2), lane (N, P, 2) and, when ``use_disks``, the disks
    (N, K, 5) with their margin already added) without the smoothness term; ``delta = step * g``
    clipped to ``max_step`` per waypoint; ``x -= delta``; waypoint 0 set to the origin. Every
    float argument is float32."""
    n, h, _ = x.shape
    p_last = lane.shape[1] - 1
    n_disks = disks.shape[1]
    eps_seg = np.float32(1e-9)
    eps_dist = np.float32(1e-6)
    zero = np.float32(0.0)
    two = np.float32(2.0)
    minus_two = np.float32(-2.0)
    gx_terms = np.empty(max(n_disks, 1), dtype=np.float32)
    gy_terms = np.empty(max(n_disks, 1), dtype=np.float32)
    for b in range(n):
        for j in range(h):
            px = x[b, j, 0]
            py = x[b, j, 1]
            kk = k[b, j]
            if track:
                best_d = np.inf
                best = kk
                for off in range(-2, 3):
                    c = min(max(kk + off, 0), p_last)
                    dx = lane[b, c, 0] - px
                    dy = lane[b, c, 1] - py
                    d = dx * dx + dy * dy
                    if d < best_d:
                        best_d = d
                        best = c
                kk = best
                k[b, j] = kk
            # lane: the nearest point on the segments next to the nearest lane point
            kp = max(kk - 1, 0)
            kn = min(kk + 1, p_last)
            f1x, f1y, d1 = _foot(px, py, lane[b, kp, 0], lane[b, kp, 1], lane[b, kk, 0], lane[b, kk, 1],
                                 eps_seg)
            f2x, f2y, d2 = _foot(px, py, lane[b, kk, 0], lane[b, kk, 1], lane[b, kn, 0], lane[b, kn, 1],
                                 eps_seg)
            if d2 < d1:
                f1x = f2x
                f1y = f2y
            gx = zero
            gy = zero
            if j == h - 1:
                gx = gx + w_goal * (two * (px - goal[b, 0]))
                gy = gy + w_goal * (two * (py - goal[b, 1]))
            else:
                gx = gx + w_goal * zero
                gy = gy + w_goal * zero
            gx = gx + w_lane * (two * (px - f1x))
            gy = gy + w_lane * (two * (py - f1y))
            if use_disks:
                # a disk that is off at this waypoint, or that the waypoint is outside, adds a zero;
                # zeros change no sum (gx is never -0), so they are skipped, and a sum of at most
                # two terms is the same in any order: only three or more need torch's order
                hf = np.float32(j)
                hits = 0
                for q in range(n_disks):
                    gx_terms[q] = zero
                    gy_terms[q] = zero
                    rho = disks[b, q, 2]
                    if not (hf >= disks[b, q, 3] and hf <= disks[b, q, 4] and rho > zero):
                        continue
                    dx = px - disks[b, q, 0]
                    dy = py - disks[b, q, 1]
                    dist = max(_norm2(dx, dy), eps_dist)
                    pen = max(rho - dist, zero)
                    if pen == zero:
                        continue
                    coef = (minus_two * pen) / dist
                    gx_terms[q] = coef * dx
                    gy_terms[q] = coef * dy
                    hits += 1
                if hits > 2:
                    gx = gx + w_col * _disk_sum(gx_terms, n_disks)
                    gy = gy + w_col * _disk_sum(gy_terms, n_disks)
                elif hits > 0:
                    sx = zero
                    sy = zero
                    for q in range(n_disks):
                        sx = sx + gx_terms[q]
                        sy = sy + gy_terms[q]
                    gx = gx + w_col * sx
                    gy = gy + w_col * sy
            dx = step * gx
            dy = step * gy
            nrm = max(_norm2(dx, dy), max_step)
            scale = (np.float32(1.0) / nrm) * max_step
            x[b, j, 0] = px - dx * scale
            x[b, j, 1] = py - dy * scale
        x[b, 0, 0] = zero
        x[b, 0, 1] = zero


@njit(cache=True)
def argmin_last(d2):
    """``d2.argmin(dim=2)`` of an (N, H, P) tensor as torch computes it: the first smallest value
    of each row, where a NaN counts as the smallest (the first NaN); (N, H) int64. The sampler's
    full nearest-lane-point search (``guidance.nearest_vertex``'s distances, then this): torch's
    reduction over a short last axis took about 1 ms a call at 8-lane MaxD, seven calls a query."""
    n, h, p_n = d2.shape
    out = np.zeros((n, h), dtype=np.int64)
    for b in range(n):
        for j in range(h):
            best = d2[b, j, 0]
            k = 0
            if best == best:
                for v in range(1, p_n):
                    val = d2[b, j, v]
                    if val != val:
                        k = v
                        break
                    if val < best:
                        best = val
                        k = v
            out[b, j] = k
    return out


def warm_up() -> None:
    """Compile (or load from the cache) the kernel, so the first planning query does not pay it."""
    f = np.float32
    x = np.zeros((1, 3, 2), dtype=np.float32)
    lane = np.zeros((1, 2, 2), dtype=np.float32)
    lane[0, 1, 0] = 1.0
    for disks in (np.zeros((1, 1, 5), dtype=np.float32), np.zeros((1, 0, 5), dtype=np.float32)):
        guide_step(x, np.zeros((1, 2), dtype=np.float32), lane, np.zeros((1, 3), dtype=np.int64), True,
                   disks, disks.shape[1] > 0, f(1.0), f(1.0), f(4.0), f(0.1), f(2.0))
    argmin_last(np.zeros((1, 3, 2), dtype=np.float32))
