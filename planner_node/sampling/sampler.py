"""Batched sampling of speed profiles from the profile prior, with inpainting and box guidance.

One :meth:`ProfileSampler.sample` call handles B queries x S samples as N = B * S independent
rows, with ONE network call per denoising step over all of them. Per step (timestep t)::

    x[:, :2] = start                      # inpainting: c_0 = v0, c_1 = v0 + a0 * knot_dt / 3
    eps = model(x, t, cond)               # conditioning embedded once per call
    x0 = clamp((x - sqrt(1 - abar) eps) / sqrt(abar))   # to the data range 0 <= c <= v_max (clamp_x0)
    out = scheduler.step(eps', t, x)      # eps' consistent with the clamped x0; DDIM or DDPM
    mean = out.mean - guide(out.mean)     # eq. 17 on the scheduler's mean, last guide_last_steps
    x = mean + (out.prev_sample - out.mean)

Box guidance (CBS constraints). A box (t0, t1, s_lo, s_hi) forbids s(t) in [s_lo, s_hi] for t in
[t0, t1]. The prior's profiles are monotone, so a sample that does not pass the box ahead
(s(t0) >= s_hi + margin) yields exactly when s(t1) <= s_lo - margin: the cost is the hinge
L = 1/2 relu(s(t1) - s_lo + margin)^2, and s(t1) = m(t1) . c is linear in the control points
(the decode row at t1), so its gradient m(t1) relu(.) is analytic. The step is the covariant
(CHOMP-style) gradient step preconditioned by P = (I + lambda D^T D)^-1, D the second difference of
the free control points, with the Newton step size 1 / (m^T P m) of the hinge: per box it is the
smallest P^-1-norm change of the free control points that moves s(t1) to s_lo - margin, spread
smoothly over the control points before t1 (a gentle, early slow-down rather than a kink).

Yielding makes the window unreachable, and the network, still conditioned on it, answers with a
hard catch-up after the box. So guided rows are also kept comfortable: acceleration and jerk at the
grid points are linear in c too (a = c @ Ba, jerk = c @ Bj), and each of ``guide_iters`` rounds
projects (same metric) onto every box's hinge, then onto the most violated of a_lo <= a <= a_hi,
|jerk| <= j_max (``guide_accel_mps2``, ``guide_jerk_mps3``), then clamps 0 <= c <= v_max; a last
box sweep closes. All these sets are half-spaces in c, so the alternating projections approach a
profile satisfying all of them where one exists, and the box has the last word. Guidance acts on
the scheduler's mean in the last ``guide_last_steps`` denoising steps (so the network smooths the
residual of the earlier ones) and only on rows with boxes: the other rows are the network's alone.

After the last step the free control points are clamped to [0, v_max] once more (``clamp_x0``; the
guided mean can leave the data range), so v >= 0 and s is monotone by the convex-hull property.

Outputs (:class:`ProfileSamples`) are float64 numpy arrays decoded exactly from the control points.
Bad input (NaN/inf, negative speeds, t_w outside (0, 6.3 s], inverted boxes/curves) raises
:class:`InvalidProfileQueryError` naming the query index; nothing is computed before validation.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch

from planner_node.sampling.checkpoint import ProfilePrior
from planner_node.sampling.diffusion import make_scheduler
from planner_node.sampling.representation import (
    CURVE_FAR_M,
    SAMPLE_BOUNDS,
    ProfileSpec,
    build_condition,
    within_bounds,
)

N_FIXED = 2
_NO_CURVE = (CURVE_FAR_M, CURVE_FAR_M, math.inf)


class Window(NamedTuple):
    """Be at progress ``s_m`` at time ``t_s`` (0 < t_s <= 6.3) with speed ``v_mps``."""

    t_s: float
    s_m: float
    v_mps: float


class CurveCap(NamedTuple):
    """The next curve spans progress [s0_m, s1_m]; speed there at most ``v_mps``."""

    s0_m: float
    s1_m: float
    v_mps: float


class Box(NamedTuple):
    """A forbidden space-time box: not inside [s_lo_m, s_hi_m] during [t0_s, t1_s]."""

    t0_s: float
    t1_s: float
    s_lo_m: float
    s_hi_m: float


@dataclass(frozen=True)
class ProfileQuery:
    """One vehicle: its start (speed, acceleration), window, speed limit, curve cap, CBS boxes."""

    v0_mps: float
    a0_mps2: float
    window: Window | tuple[float, float, float]
    v_max_mps: float = 13.89
    curve: CurveCap | tuple[float, float, float] | None = None
    boxes: tuple[Box | tuple[float, float, float, float], ...] = ()


class InvalidProfileQueryError(ValueError):
    """A query holds NaN/inf or impossible values; ``index`` is its position in the batch."""

    def __init__(self, index: int, reason: str) -> None:
        super().__init__(f"profile query {index}: {reason}")
        self.index = index
        self.reason = reason


@dataclass(frozen=True)
class ProfileSamplerConfig:
    num_steps: int = 3
    scheduler: str = "ddpm"            # "ddpm" | "ddim"
    samples_per_query: int = 1
    seed: int | None = 0               # None: nondeterministic
    max_timestep: int | None = 79      # first timestep from noise (None: M - 1)
    min_timestep: int | None = 0       # last timestep (None: trailing spacing)
    ddim_eta: float = 0.0
    clamp_x0: bool = True              # clamp x0 estimates (and the result) to 0 <= c <= v_max
    guide_last_steps: int = 2          # box guidance in the last this many denoising steps
    guide_iters: int = 10              # rounds per guided step: boxes, then the worst kinematic bound
    box_margin_m: float = 0.5          # guidance aims at s(t1) <= s_lo - margin
    smooth_metric: float = 20.0        # lambda of the covariant guidance metric (0: plain gradient)
    guide_accel_mps2: tuple[float, float] = (-4.4, 2.5)  # kinematic targets of guided rows
    guide_jerk_mps3: float = 9.5
    threads: int | None = None         # torch.set_num_threads when set

    def __post_init__(self) -> None:
        if self.scheduler not in ("ddim", "ddpm"):
            raise ValueError(f"scheduler must be 'ddim' or 'ddpm', got {self.scheduler!r}")
        for name in ("num_steps", "samples_per_query"):
            if getattr(self, name) < 1:
                raise ValueError(f"ProfileSamplerConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("guide_last_steps", "guide_iters"):
            if getattr(self, name) < 0:
                raise ValueError(f"ProfileSamplerConfig.{name} must be >= 0, got {getattr(self, name)}")
        lo, hi = self.guide_accel_mps2
        if not (lo < 0 < hi and self.guide_jerk_mps3 > 0):
            raise ValueError("guide_accel_mps2 must be (negative, positive) and guide_jerk_mps3 positive, "
                             f"got {self.guide_accel_mps2}, {self.guide_jerk_mps3}")
        for name in ("box_margin_m", "smooth_metric", "ddim_eta"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise ValueError(f"ProfileSamplerConfig.{name} must be finite and >= 0, got {v}")


@dataclass(frozen=True, eq=False)
class ProfileSamples:
    """Samples of one call, (B, S, ...) in query order; kinematics decoded exactly, float64.

    ``valid_raw``: finite differences of s at 0.1 s within :data:`SAMPLE_BOUNDS` (0 <= v <=
    v_max + 0.3, -5 <= a <= 3 m/s^2, |jerk| <= 15 m/s^3) and s monotone; ``window_error`` (B, S, 2):
    |s(t_w) - s_w| (m) and |v(t_w) - v_w| (m/s); ``box_violation``: inside a box (exact at the box's
    start and end, and at the grid points in between); ``best`` (B,): per query the valid sample
    with no box violation and the least window error (position m + speed m/s x 1 s)."""

    t_s: np.ndarray               # (H,)
    control_points: np.ndarray    # (B, S, K) m/s
    s_m: np.ndarray               # (B, S, H)
    v_mps: np.ndarray
    a_mps2: np.ndarray
    jerk_mps3: np.ndarray
    valid_raw: np.ndarray         # (B, S) bool
    window_error: np.ndarray      # (B, S, 2)
    box_violation: np.ndarray     # (B, S) bool
    best: np.ndarray              # (B,) int

    @property
    def best_s_m(self) -> np.ndarray:
        return self.s_m[np.arange(len(self.best)), self.best]

    @property
    def best_v_mps(self) -> np.ndarray:
        return self.v_mps[np.arange(len(self.best)), self.best]


def free_flow_window(v0_mps: float, v_max_mps: float = 13.89, accel_mps2: float = 2.0,
                     spec: ProfileSpec | None = None) -> Window:
    """The window of an unconstrained vehicle: its state at 6.3 s accelerating from v0 to v_max along
    a cosine ramp with peak acceleration ``accel_mps2`` (the training data's ``accelerate`` shape;
    slowing to v_max if faster)."""
    from planner_node.sampling.data import _Analytic, _ramp_duration

    spec = spec or ProfileSpec()
    dv = np.array([[v_max_mps - v0_mps]])
    dur = _ramp_duration(dv, np.array([[accel_mps2]]), np.array([[4.0]]))
    prof = _Analytic(np.array([float(v0_mps)]), np.zeros((1, 1)), dur, dv)
    t = np.array([spec.t_end_s])
    return Window(spec.t_end_s, float(prof.s(t)[0, 0]), float(prof.v(t)[0, 0]))


def _smoothing_metric(k_free: int, lam: float) -> np.ndarray:
    """P = (I + lam D^T D)^-1 with D the second difference of [0, 0, free...] (fixed points unchanged)."""
    n = k_free + 2
    d = np.zeros((n - 2, n))
    for i in range(n - 2):
        d[i, i:i + 3] = (1.0, -2.0, 1.0)
    d = d[:, 2:]
    return np.linalg.inv(np.eye(k_free) + lam * d.T @ d)


def _as_float(value, what: str, index: int) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as exc:
        raise InvalidProfileQueryError(index, f"{what} is not a number ({value!r})") from exc
    return x


class ProfileSampler:
    """Samples :class:`ProfileSamples` for a batch of :class:`ProfileQuery` from a :class:`ProfilePrior`."""

    def __init__(self, prior: ProfilePrior, config: ProfileSamplerConfig | None = None) -> None:
        self.prior = prior
        self.config = config or ProfileSamplerConfig()
        self.spec = prior.spec
        self.basis = prior.spec.basis
        kwargs = {"eta": self.config.ddim_eta} if self.config.scheduler == "ddim" else {}
        self.scheduler = make_scheduler(self.config.scheduler, prior.schedule, **kwargs)
        self.scheduler.set_timesteps(self.config.num_steps, max_timestep=self.config.max_timestep,
                                     min_timestep=self.config.min_timestep)
        self._mean, self._std = prior.normaliser.torch()
        self._metric = torch.as_tensor(
            _smoothing_metric(self.spec.n_ctrl - N_FIXED, self.config.smooth_metric), dtype=torch.float32)
        self._kin = self._kinematic_constraints()
        with torch.no_grad():
            self._time_emb = {int(t): prior.model.embed_time(int(t)) for t in self.scheduler.timesteps}

    def with_samples_per_query(self, samples_per_query: int) -> ProfileSampler:
        """A sampler of the same prior and settings drawing ``samples_per_query`` samples per query."""
        return ProfileSampler(self.prior,
                              dataclasses.replace(self.config, samples_per_query=samples_per_query))

    # ------------------------------------------------------------------ validation
    def _arrays(self, queries: Sequence[ProfileQuery]) -> dict[str, np.ndarray]:
        """Per-query float arrays, checked; raises :class:`InvalidProfileQueryError`."""
        try:  # fast path: well-formed queries of numbers (one comprehension each)
            a = np.array([(q.v0_mps, q.a0_mps2, q.v_max_mps, *q.window, *(q.curve or _NO_CURVE))
                          for q in queries], dtype=np.float64)
            bx = np.array([(i, *box) for i, q in enumerate(queries) for box in q.boxes], dtype=np.float64)
            if a.shape != (len(queries), 9) or (len(bx) and bx.shape[1] != 5) \
                    or not all(isinstance(q, ProfileQuery) for q in queries):
                raise ValueError("malformed")
        except (TypeError, ValueError, AttributeError):
            a, bx = self._arrays_slow(queries)
        return self._check(a, bx.reshape(-1, 5))

    def _arrays_slow(self, queries: Sequence[ProfileQuery]) -> tuple[np.ndarray, np.ndarray]:
        """Field by field, so that a malformed query is named."""
        rows, boxes = [], []
        for i, q in enumerate(queries):
            if not isinstance(q, ProfileQuery):
                raise InvalidProfileQueryError(i, f"expected a ProfileQuery, got {type(q).__name__}")
            try:
                tw, sw, vw = q.window
                c0, c1, vc = q.curve if q.curve is not None else _NO_CURVE
            except (TypeError, ValueError) as exc:
                raise InvalidProfileQueryError(i, f"window/curve must be 3 numbers ({exc})") from exc
            vals = (q.v0_mps, q.a0_mps2, q.v_max_mps, tw, sw, vw, c0, c1, vc)
            names = ("v0", "a0", "v_max", "t_w", "s_w", "v_w", "curve s0", "curve s1", "curve cap")
            rows.append([_as_float(v, n, i) for v, n in zip(vals, names, strict=True)])
            for box in q.boxes:
                try:
                    b = [_as_float(v, "box", i) for v in box]
                except TypeError as exc:
                    raise InvalidProfileQueryError(i, f"box {box!r} is not 4 numbers") from exc
                if len(b) != 4:
                    raise InvalidProfileQueryError(i, f"box {box!r} is not 4 numbers")
                boxes.append((i, *b))
        return np.asarray(rows, dtype=np.float64).reshape(-1, 9), np.asarray(boxes, dtype=np.float64)

    def _check(self, a: np.ndarray, bx: np.ndarray) -> dict[str, np.ndarray]:
        v0, a0, vmax, tw, sw, vw, c0, c1, vc = a.T
        no_curve = np.isposinf(vc)  # CurveCap(..., inf) means no cap, like curve=None
        vc = np.where(no_curve, vmax, vc)
        t_end = self.spec.t_end_s
        checks = [
            (~np.isfinite(a[:, :8]).all(axis=1) | ~np.isfinite(vc), "NaN or inf in v0/a0/v_max/window/curve"),
            (v0 < 0, "negative start speed v0"),
            (~(vmax > 0), "v_max must be positive"),
            (~((tw > 0) & (tw <= t_end + 1e-9)), f"window time t_w outside the horizon (0, {t_end:.1f}] s"),
            (sw < 0, "window position s_w negative"),
            (vw < 0, "negative window speed v_w"),
            (~no_curve & ((c1 < c0) | (vc < 0)), "curve needs s0 <= s1 and a cap >= 0"),
        ]
        for bad, reason in checks:
            if bad.any():
                i = int(np.argmax(bad))
                raise InvalidProfileQueryError(i, f"{reason} (v0={v0[i]}, a0={a0[i]}, window=({tw[i]}, "
                                                  f"{sw[i]}, {vw[i]}), v_max={vmax[i]})")
        if len(bx):
            bad = ~np.isfinite(bx).all(axis=1) | (bx[:, 2] < bx[:, 1]) | (bx[:, 4] < bx[:, 3])
            if bad.any():
                j = int(np.argmax(bad))
                raise InvalidProfileQueryError(int(bx[j, 0]), f"box {tuple(bx[j, 1:])} is not finite with "
                                                              "t0 <= t1 and s_lo <= s_hi")
        a0 = np.maximum(a0, -3.0 * v0 / self.spec.knot_dt_s)  # keeps c_1 >= 0 (as in the data)
        return {"v0": v0, "a0": a0, "v_max": vmax, "t_w": tw, "s_w": sw, "v_w": vw,
                "s_c0": np.where(no_curve, CURVE_FAR_M, c0),
                "s_c1": np.where(no_curve, CURVE_FAR_M, c1), "v_c": vc, "boxes": bx}

    # ------------------------------------------------------------------ guidance
    def _box_tensors(self, bx: np.ndarray, n_queries: int, s: int):
        """Per row (N = B * S) padded box tensors: rows at t0/t1, P m(t1), 1 / m^T P m, bounds."""
        if not len(bx):
            return None
        t_end = self.spec.t_end_s
        keep = bx[:, 1] <= t_end  # boxes starting after the horizon cannot be violated in it
        bx = bx[keep]
        if not len(bx):
            return None
        q = bx[:, 0].astype(int)
        counts = np.bincount(q, minlength=n_queries)
        nb = int(counts.max())
        slot = np.zeros(len(bx), dtype=int)
        order = np.argsort(q, kind="stable")
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        slot[order] = np.arange(len(bx)) - starts[q[order]]
        t0 = np.clip(bx[:, 1], 0.0, t_end)
        t1 = np.clip(bx[:, 2], 0.0, t_end)
        m0 = self.basis.rows_s(t0)
        m1 = self.basis.rows_s(t1)
        k = self.spec.n_ctrl
        shape = (n_queries, nb)
        rows0 = np.zeros((*shape, k))
        rows1 = np.zeros((*shape, k))
        lo = np.zeros(shape)
        hi = np.zeros(shape)
        t0s = np.zeros(shape)
        t1s = np.zeros(shape)
        mask = np.zeros(shape, dtype=bool)
        rows0[q, slot], rows1[q, slot] = m0, m1
        lo[q, slot], hi[q, slot] = bx[:, 3], bx[:, 4]
        t0s[q, slot], t1s[q, slot] = t0, t1
        mask[q, slot] = True
        metric = self._metric.double().numpy()
        pm = rows1[..., N_FIXED:] @ metric.T                         # (B, nb, K-2)
        den = np.maximum((pm * rows1[..., N_FIXED:]).sum(-1), 1e-9)  # m^T P m
        # guidance works on the rows with boxes only (queries with a box, all their samples)
        with_box = np.nonzero(mask.any(axis=1))[0]
        rows = (with_box[:, None] * s + np.arange(s)[None]).reshape(-1)
        qrow = rows // s
        sub = lambda x: torch.as_tensor(x[qrow], dtype=torch.float32)  # noqa: E731
        return {"rows0": rows0, "rows1": rows1, "lo": lo, "hi": hi, "t0": t0s, "t1": t1s, "mask": mask,
                "t_idx": torch.as_tensor(rows, dtype=torch.long),
                "t_rows0": sub(rows0), "t_rows1": sub(rows1), "t_pm": sub(pm / den[..., None]),
                "t_lo": sub(lo), "t_hi": sub(hi), "t_mask": torch.as_tensor(mask[qrow])}

    def _kinematic_constraints(self) -> dict[str, torch.Tensor]:
        """Two-sided rows |g . c - mid| <= half for a_lo <= a <= a_hi at the grid points and
        |jerk| <= j_max at the knots (jerk is piecewise linear between knots, so that is its exact
        maximum), with their covariant projection directions P g_free / (g_free^T P g_free); rows the
        free control points cannot change (a(0) = a0) are dropped."""
        lo, hi = self.config.guide_accel_mps2
        jm = self.config.guide_jerk_mps3
        knots = np.unique(self.basis.knots)
        g = np.concatenate([self.basis.Ba, self.basis.at(knots)[3].T], axis=1)   # (K, H + n_knots)
        h = self.basis.Ba.shape[1]
        mid = np.concatenate([np.full(h, (hi + lo) / 2), np.zeros(len(knots))])
        half = np.concatenate([np.full(h, (hi - lo) / 2), np.full(len(knots), jm)])
        metric = self._metric.double().numpy()
        gf = g[N_FIXED:]
        pg = metric @ gf
        den = (gf * pg).sum(0)
        keep = den > 1e-9
        f32 = lambda x: torch.as_tensor(np.ascontiguousarray(x), dtype=torch.float32)  # noqa: E731
        return {"g": f32(g[:, keep]), "mid": f32(mid[keep]), "half": f32(half[keep]),
                "dir": f32((pg[:, keep] / den[keep]).T), "scale": f32(np.sqrt(den[keep]))}

    def _box_sweep(self, c: torch.Tensor, box: dict) -> bool:
        """One covariant hinge projection per box, in place on c (n, K) m/s; whether any row moved."""
        margin = self.config.box_margin_m
        moved = False
        for j in range(box["t_rows1"].shape[1]):
            s1 = (c * box["t_rows1"][:, j]).sum(-1)
            s0 = (c * box["t_rows0"][:, j]).sum(-1)
            r = s1 - (box["t_lo"][:, j] - margin)
            active = box["t_mask"][:, j] & (r > 0) & (s0 < box["t_hi"][:, j] + margin)
            step = torch.where(active, r, torch.zeros_like(r))
            c[:, N_FIXED:] -= step[:, None] * box["t_pm"][:, j]
            moved = moved or bool(active.any())
        return moved

    def _guide(self, c: torch.Tensor, box: dict, vmax_row: torch.Tensor) -> torch.Tensor:
        """Guidance of control points c (n, K), m/s, of the rows with boxes; returns the moved c.

        Each round: project onto every box's hinge, then onto the most violated kinematic bound (the
        catch-up after yielding must stay comfortable), then clamp to 0 <= c <= v_max; finally the
        boxes once more. All constraints are half-spaces in c, so these alternating projections
        approach a point that satisfies them all where one exists."""
        c = c.clone()
        kin = self._kin
        for _ in range(self.config.guide_iters):
            moved = self._box_sweep(c, box)
            dev = c @ kin["g"] - kin["mid"]
            viol = (dev.abs() - kin["half"]) / kin["scale"]              # (n, n_kin), P-distance units
            worst, idx = viol.max(dim=1)
            if not moved and float(worst.max()) <= 0.0:
                break  # every row satisfies every constraint
            step = (worst * kin["scale"][idx]).clamp(min=0.0) * dev.gather(1, idx[:, None])[:, 0].sign()
            c[:, N_FIXED:] -= step[:, None] * kin["dir"][idx]
            c[:, N_FIXED:] = c[:, N_FIXED:].clamp(min=0.0).minimum(vmax_row)
        self._box_sweep(c, box)
        return c

    # ------------------------------------------------------------------ sampling
    def sample(self, queries: Sequence[ProfileQuery]) -> ProfileSamples:
        cfg = self.config
        if len(queries) == 0:
            raise ValueError("sample() needs at least one query")
        q = self._arrays(queries)
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        b, s, k = len(queries), cfg.samples_per_query, self.spec.n_ctrl
        n = b * s
        cond = build_condition(self.spec, q["v0"], q["a0"], q["t_w"], q["s_w"], q["v_w"], q["v_max"],
                               q["s_c0"], q["s_c1"], q["v_c"])
        fixed_c = torch.as_tensor(self.spec.start_control_points(q["v0"], q["a0"]), dtype=torch.float32)
        mean, std = self._mean, self._std
        fixed = ((fixed_c - mean[:N_FIXED]) / std[:N_FIXED]).repeat_interleave(s, dim=0)
        vmax_row = torch.as_tensor(q["v_max"], dtype=torch.float32).repeat_interleave(s)[:, None]
        lo_x = (0.0 - mean) / std
        hi_x = (vmax_row - mean) / std
        box = self._box_tensors(q["boxes"], b, s)
        gen = torch.Generator()
        if cfg.seed is None:
            gen.seed()
        else:
            gen.manual_seed(int(cfg.seed))
        sched = self.scheduler
        steps = list(sched.timesteps)
        guided = set(steps[len(steps) - cfg.guide_last_steps:]) if box is not None else set()
        noisy = cfg.scheduler == "ddpm" or cfg.ddim_eta > 0
        model = self.prior.model
        with torch.inference_mode():
            cond_emb = model.embed_condition(torch.as_tensor(cond)).repeat_interleave(s, dim=0)
            x = torch.randn((n, k), generator=gen)
            x[:, :N_FIXED] = fixed
            for t in steps:
                eps = model.denoise(x, self._time_emb[int(t)], cond_emb)
                if cfg.clamp_x0:
                    abar = float(sched.alphas_cumprod[int(t)])
                    x0 = (x - math.sqrt(1 - abar) * eps) / math.sqrt(abar)
                    x0 = torch.maximum(torch.minimum(x0, hi_x), lo_x)
                    x0[:, :N_FIXED] = fixed
                    eps = (x - math.sqrt(abar) * x0) / math.sqrt(1 - abar)
                noise = torch.randn((n, k), generator=gen) if noisy else None
                out = sched.step(eps, int(t), x, noise=noise)
                mu = out.mean
                if t in guided:
                    idx = box["t_idx"]
                    c = self._guide(mu[idx] * std + mean, box, vmax_row[idx])
                    mu = mu.clone()
                    mu[idx] = (c - mean) / std
                x = mu + (out.prev_sample - out.mean)
                x[:, :N_FIXED] = fixed
            ctrl = x * std + mean
            if cfg.clamp_x0:
                free = ctrl[:, N_FIXED:]
                ctrl[:, N_FIXED:] = torch.maximum(torch.minimum(free, vmax_row), torch.zeros_like(free))
            ctrl[:, :N_FIXED] = fixed_c.repeat_interleave(s, dim=0)
        return self._finish(ctrl.double().numpy().reshape(b, s, k), q, box)

    def _finish(self, ctrl: np.ndarray, q: dict, box: dict | None) -> ProfileSamples:
        dec = self.basis.decode(ctrl)
        s_m = dec["s_m"]
        valid = within_bounds(s_m, dec["v_mps"], q["v_max"][:, None], self.spec.dt_s, SAMPLE_BOUNDS)
        rows_s, rows_v = self.basis.rows_s(q["t_w"]), self.basis.rows_v(q["t_w"])
        err_s = np.abs(np.einsum("bsk,bk->bs", ctrl, rows_s) - q["s_w"][:, None])
        err_v = np.abs(np.einsum("bsk,bk->bs", ctrl, rows_v) - q["v_w"][:, None])
        viol = np.zeros(ctrl.shape[:2], dtype=bool)
        if box is not None:
            s0 = np.einsum("bsk,bjk->bsj", ctrl, box["rows0"])
            s1 = np.einsum("bsk,bjk->bsj", ctrl, box["rows1"])
            lo, hi = box["lo"][:, None], box["hi"][:, None]
            overlap = (s1 >= lo) & (s0 <= hi)  # exact for monotone s
            t = self.spec.times()
            in_time = (t[None, None, :] >= box["t0"][..., None]) & (t[None, None, :] <= box["t1"][..., None])
            inside = (s_m[:, :, None, :] >= lo[..., None]) & (s_m[:, :, None, :] <= hi[..., None])
            grid = (inside & in_time[:, None]).any(-1)
            viol = ((overlap | grid) & box["mask"][:, None]).any(-1)
        score = err_s + err_v + 1e6 * ~valid + 1e3 * viol
        return ProfileSamples(
            t_s=self.spec.times(), control_points=ctrl, s_m=s_m, v_mps=dec["v_mps"], a_mps2=dec["a_mps2"],
            jerk_mps3=dec["jerk_mps3"], valid_raw=valid, window_error=np.stack([err_s, err_v], axis=-1),
            box_violation=viol, best=np.argmin(score, axis=1),
        )
