"""A speed profile as K velocity control points of a clamped cubic B-spline, and its exact decode.

A sample is a vehicle's progress s(t) along its reference path (metres, s(0) = 0) at the
``H`` = 64 times t_h = h * 0.1 s (h = 0..63, point 0 = now, last point 6.3 s). It is stored as the
``K`` control points c (m/s) of the velocity v(t) = sum_k c_k N_k(t), a clamped cubic B-spline on
[0, 6.3 s] with uniform interior knots (spacing ``knot_dt = 6.3 / (K - 3)``). Everything else is
linear in c and exact:

- v(t) = c @ Bv, a(t) = v'(t) = c @ Ba, jerk(t) = v''(t) = c @ Bj: B-spline derivatives;
- s(t) = integral_0^t v = c @ M: the integral of a degree-3 B-spline is a degree-4 B-spline on the
  knots padded by one at each end, with coefficients the running sums of c_k (u_{k+4} - u_k) / 4;
  so decoding the whole horizon is one matmul.

Why it is smooth: v is C2 (jerk continuous, piecewise linear), and the convex-hull property bounds
v by its control points: c in [0, v_max] gives 0 <= v <= v_max everywhere, and s is monotone.

Start inpainting: a clamped spline has v(0) = c_0 and v'(0) = 3 (c_1 - c_0) / knot_dt, so the
first two control points are fixed by the vehicle's speed v0 and acceleration a0
(:meth:`ProfileSpec.start_control_points`); they are overwritten after every denoising step.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import asdict, dataclass
from functools import cached_property

import numpy as np
import torch

#: curve fields of a query without a curve ahead (or one far away): starts/ends here, cap = v_max
CURVE_FAR_M = 100.0


@dataclass(frozen=True)
class ProfileSpec:
    """Geometry of the representation and the conditioning scales (stored in checkpoints)."""

    horizon: int = 64
    dt_s: float = 0.1
    n_ctrl: int = 16
    v_ref_mps: float = 13.89      # speed scale of the conditioning (the default speed limit)
    s_ref_m: float = 90.0         # distance scale of the conditioning (~ v_ref * 6.3 s)
    a_ref_mps2: float = 3.0       # acceleration scale of the conditioning

    def __post_init__(self) -> None:
        if self.horizon < 4 or self.n_ctrl < 5:
            raise ValueError(f"horizon must be >= 4 and n_ctrl >= 5, got {self.horizon}, {self.n_ctrl}")
        for name in ("dt_s", "v_ref_mps", "s_ref_m", "a_ref_mps2"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"ProfileSpec.{name} must be positive and finite, got {v}")

    @property
    def t_end_s(self) -> float:
        return (self.horizon - 1) * self.dt_s

    @property
    def knot_dt_s(self) -> float:
        return self.t_end_s / (self.n_ctrl - 3)

    @property
    def cond_dim(self) -> int:
        return COND_DIM

    def times(self) -> np.ndarray:
        return np.arange(self.horizon) * self.dt_s

    def knots(self) -> np.ndarray:
        inner = np.linspace(0.0, self.t_end_s, self.n_ctrl - 2)
        return np.concatenate([[0.0] * 3, inner, [self.t_end_s] * 3])

    def start_control_points(self, v0: np.ndarray, a0: np.ndarray) -> np.ndarray:
        """(N, 2) control points c_0, c_1 with v(0) = v0 and v'(0) = a0."""
        v0 = np.asarray(v0, dtype=np.float64)
        a0 = np.asarray(a0, dtype=np.float64)
        return np.stack([v0, v0 + a0 * self.knot_dt_s / 3.0], axis=-1)

    def to_dict(self) -> dict:
        return asdict(self)

    @cached_property
    def basis(self) -> SplineBasis:
        return SplineBasis(self)


def bspline_basis(t: np.ndarray, knots: np.ndarray, degree: int) -> np.ndarray:
    """Cox-de Boor: (len(t), len(knots) - degree - 1) basis values; the right end is included."""
    t = np.asarray(t, dtype=np.float64)
    u = np.asarray(knots, dtype=np.float64)
    n0 = len(u) - 1
    b = ((u[None, :-1] <= t[:, None]) & (t[:, None] < u[None, 1:])).astype(np.float64)
    last = int(np.nonzero(u[1:] > u[:-1])[0][-1])  # the last non-empty knot interval
    b[t >= u[-1], :] = 0.0
    b[t >= u[-1], last] = 1.0
    for p in range(1, degree + 1):
        n = n0 - p
        nb = np.zeros((len(t), n))
        for i in range(n):
            d1 = u[i + p] - u[i]
            d2 = u[i + p + 1] - u[i + 1]
            if d1 > 0:
                nb[:, i] += (t - u[i]) / d1 * b[:, i]
            if d2 > 0:
                nb[:, i] += (u[i + p + 1] - t) / d2 * b[:, i + 1]
        b = nb
    return b


def _derivative_matrix(knots: np.ndarray, degree: int) -> np.ndarray:
    """D (n - 1, n): control points of the derivative spline (degree - 1, knots[1:-1]) = D @ c."""
    n = len(knots) - degree - 1
    d = np.zeros((n - 1, n))
    for i in range(n - 1):
        span = knots[i + degree + 1] - knots[i + 1]
        if span > 0:
            d[i, i] = -degree / span
            d[i, i + 1] = degree / span
    return d


def _integral_matrix(knots: np.ndarray, degree: int) -> np.ndarray:
    """L (n + 1, n): control points of the integral from knots[0] (degree + 1, knots padded) = L @ c."""
    n = len(knots) - degree - 1
    w = np.array([(knots[j + degree + 1] - knots[j]) / (degree + 1) for j in range(n)])
    lm = np.zeros((n + 1, n))
    for i in range(1, n + 1):
        lm[i, :i] = w[:i]
    return lm


class SplineBasis:
    """The linear maps from control points (K,) to s, v, a, jerk at any times, float64.

    ``M``, ``Bv``, ``Ba``, ``Bj`` are (K, H) on the horizon grid (``s = c @ M``); ``at(t)`` gives the
    rows for arbitrary times (the window time, a box's start and end)."""

    def __init__(self, spec: ProfileSpec) -> None:
        self.spec = spec
        u = spec.knots()
        self.knots = u
        self._d1 = _derivative_matrix(u, 3)                       # (K-1, K), degree 2 on u[1:-1]
        self._d2 = _derivative_matrix(u[1:-1], 2) @ self._d1      # (K-2, K), degree 1 on u[2:-2]
        self._int = _integral_matrix(u, 3)                        # (K+1, K), degree 4 on padded u
        self._u_int = np.concatenate([[u[0]], u, [u[-1]]])
        grid = spec.times()
        self.M, self.Bv, self.Ba, self.Bj = (m.T.copy() for m in self.at(grid))

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(len(t), K) rows of s, v, a, jerk at times ``t`` (clipped to the horizon)."""
        t = np.clip(np.asarray(t, dtype=np.float64).reshape(-1), 0.0, self.spec.t_end_s)
        u = self.knots
        rows_s = bspline_basis(t, self._u_int, 4) @ self._int
        rows_v = bspline_basis(t, u, 3)
        rows_a = bspline_basis(t, u[1:-1], 2) @ self._d1
        rows_j = bspline_basis(t, u[2:-2], 1) @ self._d2
        return rows_s, rows_v, rows_a, rows_j

    @cached_property
    def _pieces(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per knot interval, the s and v rows as polynomials in tau = t - interval start:
        (n_int + 1,) breaks and (n_int, 5, K) coefficients of tau^0..tau^4 (exact: degree <= 4)."""
        breaks = np.unique(self.knots)
        cs, cv = [], []
        for lo, hi in itertools.pairwise(breaks):
            tau = np.linspace(0.0, hi - lo, 7)[1:-1]  # interior points: unambiguous interval
            vander = tau[:, None] ** np.arange(5)[None]
            rows_s, rows_v = self.at(lo + tau)[:2]
            cs.append(np.linalg.solve(vander, rows_s))
            cv.append(np.linalg.solve(vander, rows_v))
        return breaks, np.stack(cs), np.stack(cv)

    def _eval_pieces(self, t: np.ndarray, coef: np.ndarray) -> np.ndarray:
        breaks = self._pieces[0]
        t = np.clip(np.asarray(t, dtype=np.float64).reshape(-1), 0.0, self.spec.t_end_s)
        i = np.clip(np.searchsorted(breaks, t, side="right") - 1, 0, len(breaks) - 2)
        powers = (t - breaks[i])[:, None] ** np.arange(5)[None]
        return (powers[:, :, None] * coef[i]).sum(axis=1)

    def rows_s(self, t: np.ndarray) -> np.ndarray:
        """(len(t), K) rows of s only (``s(t) = rows @ c``), from the piecewise polynomials (fast)."""
        return self._eval_pieces(t, self._pieces[1])

    def rows_v(self, t: np.ndarray) -> np.ndarray:
        """(len(t), K) rows of v only."""
        return self._eval_pieces(t, self._pieces[2])

    @cached_property
    def torch_M(self) -> torch.Tensor:
        return torch.as_tensor(self.M, dtype=torch.float32)

    def decode(self, ctrl: np.ndarray) -> dict[str, np.ndarray]:
        """Control points (..., K) m/s -> s, v, a, jerk (..., H) in float64."""
        c = np.asarray(ctrl, dtype=np.float64)
        return {"s_m": c @ self.M, "v_mps": c @ self.Bv, "a_mps2": c @ self.Ba, "jerk_mps3": c @ self.Bj}


def finite_difference_kinematics(s_m: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speeds (..., H-1), accelerations (..., H-2) and jerks (..., H-3) by finite differences of s.

    The one definition behind the training-data bounds and the sampler's ``valid_raw`` flag: what an
    executor that interpolates the 0.1 s positions would see."""
    s = np.asarray(s_m, dtype=np.float64)
    v = np.diff(s, axis=-1) / dt_s
    a = np.diff(v, axis=-1) / dt_s
    j = np.diff(a, axis=-1) / dt_s
    return v, a, j


@dataclass(frozen=True)
class KinematicBounds:
    v_tol_mps: float          # v <= v_max + v_tol
    a_min_mps2: float
    a_max_mps2: float
    jerk_max_mps3: float
    v_floor_mps: float = -1e-6  # v >= this (float rounding); s is then monotone


#: what every training profile satisfies
DATA_BOUNDS = KinematicBounds(v_tol_mps=0.1, a_min_mps2=-4.5, a_max_mps2=2.6, jerk_max_mps3=10.0)
#: what a raw sample must satisfy to be flagged ``valid_raw``
SAMPLE_BOUNDS = KinematicBounds(v_tol_mps=0.3, a_min_mps2=-5.0, a_max_mps2=3.0, jerk_max_mps3=15.0)


def within_bounds(
    s_m: np.ndarray, v_spline_mps: np.ndarray, v_max_mps: np.ndarray, dt_s: float, bounds: KinematicBounds
) -> np.ndarray:
    """(...,) bool: finite-difference speed/accel/jerk of s and the spline speed within ``bounds``.

    ``v_max_mps`` broadcasts against the leading axes of ``s_m``."""
    v, a, j = finite_difference_kinematics(s_m, dt_s)
    vmax = np.asarray(v_max_mps, dtype=np.float64)[..., None]
    ok = np.isfinite(s_m).all(axis=-1)
    ok &= (v >= bounds.v_floor_mps).all(axis=-1) & (v <= vmax + bounds.v_tol_mps).all(axis=-1)
    ok &= (v_spline_mps >= bounds.v_floor_mps).all(axis=-1)
    ok &= (v_spline_mps <= vmax + bounds.v_tol_mps).all(axis=-1)
    ok &= (a >= bounds.a_min_mps2).all(axis=-1) & (a <= bounds.a_max_mps2).all(axis=-1)
    ok &= (np.abs(j) <= bounds.jerk_max_mps3).all(axis=-1)
    return ok


#: conditioning features, in order (see :func:`build_condition`)
COND_FIELDS = (
    "v0", "a0", "t_w", "s_w", "v_w", "mean_speed_to_window", "mean_accel_to_window",
    "v_max", "has_curve", "s_c0", "s_c1", "v_c",
)
COND_DIM = len(COND_FIELDS)


def build_condition(
    spec: ProfileSpec,
    v0: np.ndarray,
    a0: np.ndarray,
    t_w: np.ndarray,
    s_w: np.ndarray,
    v_w: np.ndarray,
    v_max: np.ndarray,
    s_c0: np.ndarray,
    s_c1: np.ndarray,
    v_c: np.ndarray,
) -> np.ndarray:
    """(N, COND_DIM) float32 conditioning vectors, each feature of order one.

    Speeds / v_ref, accelerations / a_ref, t_w / 6.3 s, distances / s_ref; two derived window
    features an MLP would otherwise have to learn to divide for (the mean speed s_w / t_w and the
    mean acceleration (v_w - v0) / t_w to the window); a curve flag, its start/end clipped to
    [-20 m, CURVE_FAR_M] (no curve: both at CURVE_FAR_M, cap v_max)."""
    f = [np.asarray(x, dtype=np.float64).reshape(-1) for x in (v0, a0, t_w, s_w, v_w, v_max, s_c0, s_c1, v_c)]
    v0, a0, t_w, s_w, v_w, v_max, s_c0, s_c1, v_c = f
    tw = np.maximum(t_w, 0.3)
    has_curve = (s_c0 < CURVE_FAR_M).astype(np.float64)
    c0 = np.clip(s_c0, -20.0, CURVE_FAR_M)
    c1 = np.clip(s_c1, -20.0, CURVE_FAR_M)
    vc = np.where(has_curve > 0, np.minimum(v_c, v_max), v_max)
    cols = [
        v0 / spec.v_ref_mps,
        a0 / spec.a_ref_mps2,
        t_w / spec.t_end_s,
        s_w / spec.s_ref_m,
        v_w / spec.v_ref_mps,
        s_w / tw / spec.v_ref_mps,
        np.clip((v_w - v0) / tw / spec.a_ref_mps2, -3.0, 3.0),
        v_max / spec.v_ref_mps,
        has_curve,
        c0 / spec.s_ref_m,
        c1 / spec.s_ref_m,
        vc / spec.v_ref_mps,
    ]
    return np.stack(cols, axis=1).astype(np.float32)


@dataclass(frozen=True, eq=False)
class ControlNormaliser:
    """Per-control-point affine normalisation x = (c - mean) / std with training-set statistics."""

    mean: np.ndarray  # (K,) m/s
    std: np.ndarray   # (K,) m/s

    @staticmethod
    def fit(ctrl: np.ndarray, min_std: float = 0.05) -> ControlNormaliser:
        c = np.asarray(ctrl, dtype=np.float64)
        return ControlNormaliser(mean=c.mean(axis=0).astype(np.float32),
                                 std=np.maximum(c.std(axis=0), min_std).astype(np.float32))

    def encode(self, ctrl: np.ndarray) -> np.ndarray:
        return ((np.asarray(ctrl) - self.mean) / self.std).astype(np.float32)

    def decode(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=np.float64) * self.std + self.mean

    def torch(self) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.as_tensor(self.mean, dtype=torch.float32), torch.as_tensor(self.std, dtype=torch.float32)


__all__ = [
    "COND_DIM",
    "COND_FIELDS",
    "CURVE_FAR_M",
    "DATA_BOUNDS",
    "SAMPLE_BOUNDS",
    "ControlNormaliser",
    "KinematicBounds",
    "ProfileSpec",
    "SplineBasis",
    "bspline_basis",
    "build_condition",
    "finite_difference_kinematics",
    "within_bounds",
]
