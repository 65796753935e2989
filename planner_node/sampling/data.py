"""Seeded, vectorised training profiles: what a vehicle approaching a 4-leg intersection does.

Every profile starts as an analytic speed curve: a base speed plus up to three cosine ramps
``dv * (1 - cos(pi x)) / 2`` (x from 0 to 1 over the ramp's duration T). A ramp of size dv with a
wanted peak acceleration alpha lasts T = pi |dv| / (2 alpha), stretched so that its peak jerk
pi^2 |dv| / (2 T^2) stays below a drawn comfort limit (2..7 m/s^3) and T >= 0.8 s. Ramps never
overlap and may have started before t = 0 (so the vehicle can be mid-manoeuvre now: a0 != 0).

Kinds (fractions of the data set):

- ``cruise`` (10 %): constant speed, standstill included, sometimes a gentle drift of <= 1.5 m/s;
- ``accelerate`` (22 %): from rest or moving to v_max (or a lower target) at 0.5..2.6 m/s^2,
  possibly after waiting;
- ``slow_and_go`` (25 %): slow down smoothly (0.5..3.5 m/s^2, sometimes to a standstill), hold,
  accelerate again (0.5..2.6 m/s^2): meeting a later window upstream of the junction;
- ``stop`` (18 %): brake (0.8..4 m/s^2) to a standstill by 5.8 s and wait (standstill is exact:
  control points whose support has v = 0 are 0, so v(6.3 s) = 0 and s stays at the stop point);
- ``curve`` (13 %): slow to a curve's cap (2.5..10 m/s), hold it through the curve, accelerate out
  (a quarter are already in the curve now);
- ``general`` (12 %): two ramps to random speeds at 0.3..3 m/s^2.

The speed limit v_max is 13.89 m/s for 75 % of the profiles, U(8, 13.89) for the others.

Each analytic curve is then fitted by the representation itself (least squares on a 0.05 s grid,
with c_0, c_1 fixed by the curve's v(0), a(0), the other control points clipped to [0, v_max]),
and a profile is kept only if the DECODED spline satisfies :data:`DATA_BOUNDS` (finite differences
of s at 0.1 s: 0 <= v <= v_max + 0.1, -4.5 <= a <= 2.6 m/s^2, |jerk| <= 10 m/s^3, v never
negative); rejected profiles are replaced by fresh draws. The conditioning is read from the decoded
profile, so the data are self-consistent: the window (t_w, s(t_w), v(t_w)) with t_w = 6.3 s for 35 %
(70 % for stops: the window is far away, s_w is the stop point, v_w = 0) and U(0.5, 6.3) s
otherwise; the curve (s_c0, s_c1, v_c) over the hold of a ``curve`` profile with v_c = the highest
speed inside it + U(0, 0.3); for 55 % of the other profiles a curve that does not bind (v_c >= the
speed they have inside it), else none (CURVE_FAR_M, v_max).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner_node.sampling.representation import (
    CURVE_FAR_M,
    DATA_BOUNDS,
    ProfileSpec,
    build_condition,
    within_bounds,
)

V_MAX_DEFAULT = 13.89
KINDS = ("cruise", "accelerate", "slow_and_go", "stop", "curve", "general")
KIND_SHARES = (0.10, 0.22, 0.25, 0.18, 0.13, 0.12)
N_RAMPS = 3
_FIT_DT = 0.05
_FAR_T = 1.0e3  # start time of an unused ramp
STOP_BY_S = 5.8  # stops are over by then (the last interior knot of the default spline)


@dataclass(frozen=True, eq=False)
class ProfileData:
    """``ctrl`` (N, K) float32 control points (m/s) and the raw conditioning fields (N,) float64."""

    ctrl: np.ndarray
    v0: np.ndarray
    a0: np.ndarray
    t_w: np.ndarray
    s_w: np.ndarray
    v_w: np.ndarray
    v_max: np.ndarray
    s_c0: np.ndarray
    s_c1: np.ndarray
    v_c: np.ndarray
    kind: np.ndarray  # (N,) int8 index into KINDS

    def __len__(self) -> int:
        return len(self.ctrl)

    def condition(self, spec: ProfileSpec) -> np.ndarray:
        return build_condition(spec, self.v0, self.a0, self.t_w, self.s_w, self.v_w, self.v_max,
                               self.s_c0, self.s_c1, self.v_c)

    def subset(self, idx: np.ndarray) -> ProfileData:
        return ProfileData(**{k: getattr(self, k)[idx] for k in _FIELDS})


_FIELDS = ("ctrl", "v0", "a0", "t_w", "s_w", "v_w", "v_max", "s_c0", "s_c1", "v_c", "kind")


def _ramp_duration(dv: np.ndarray, alpha: np.ndarray, jerk: np.ndarray) -> np.ndarray:
    adv = np.abs(dv)
    return np.maximum.reduce([np.pi * adv / (2 * alpha), np.sqrt(np.pi ** 2 * adv / (2 * jerk)),
                              np.full_like(adv, 0.8)])


def _ramp_integral(t: np.ndarray, ts: np.ndarray, dur: np.ndarray) -> np.ndarray:
    """int_{ts}^{t} (1 - cos(pi x)) / 2 dt' with x = clip((t' - ts) / dur, 0, 1)."""
    u = np.clip(t - ts, 0.0, dur)
    inside = u / 2 - dur / (2 * np.pi) * np.sin(np.pi * u / dur)
    return inside + np.maximum(t - ts - dur, 0.0)


class _Analytic:
    """Base speed + ramps (N, R); v, a and s (from t = 0) at times (T,) or (N, T)."""

    def __init__(self, base: np.ndarray, ts: np.ndarray, dur: np.ndarray, dv: np.ndarray) -> None:
        self.base, self.ts, self.dur, self.dv = base, ts, dur, dv

    def _x(self, t: np.ndarray) -> np.ndarray:
        t = np.broadcast_to(t, (len(self.base), np.shape(t)[-1]))
        return t, np.clip((t[:, None, :] - self.ts[..., None]) / self.dur[..., None], 0.0, 1.0)

    def v(self, t: np.ndarray) -> np.ndarray:
        _, x = self._x(t)
        return self.base[:, None] + (self.dv[..., None] * (1 - np.cos(np.pi * x)) / 2).sum(axis=1)

    def a(self, t: np.ndarray) -> np.ndarray:
        _, x = self._x(t)
        rate = self.dv[..., None] * np.pi / (2 * self.dur[..., None]) * np.sin(np.pi * x)
        return rate.sum(axis=1)

    def _big_v(self, t: np.ndarray) -> np.ndarray:
        t = np.broadcast_to(t, (len(self.base), np.shape(t)[-1]))
        r = _ramp_integral(t[:, None, :], self.ts[..., None], self.dur[..., None])
        return self.base[:, None] * t + (self.dv[..., None] * r).sum(axis=1)

    def s(self, t: np.ndarray) -> np.ndarray:
        return self._big_v(t) - self._big_v(np.zeros((1,)))


def _draw_profiles(rng: np.random.Generator, kind: np.ndarray, v_max: np.ndarray):
    """Ramp parameters per kind; returns the analytic profiles and the curve-hold times (N, 2)."""
    n = len(kind)
    u = lambda lo, hi: rng.uniform(lo, hi, n)  # noqa: E731
    levels = np.zeros((n, N_RAMPS + 1))
    alpha = np.ones((n, N_RAMPS))
    jerk = rng.uniform(2.0, 7.0, (n, N_RAMPS))
    gap = np.zeros((n, N_RAMPS))           # hold before ramp r (r >= 1)
    start_frac = np.zeros(n)              # first ramp start in units of its duration (or seconds)
    start_abs = np.full(n, np.nan)
    used = np.zeros((n, N_RAMPS), bool)
    in_curve = np.zeros(n, bool)
    fr = lambda lo, hi: rng.uniform(lo, hi, n) * v_max  # noqa: E731  # speed as a share of v_max

    k = kind
    # cruise
    m = k == 0
    c0 = np.where(rng.random(n) < 0.25, 0.0, np.where(rng.random(n) < 0.33, v_max, fr(0, 1)))
    drift = np.where(rng.random(n) < 0.5, 0.0, u(-1.5, 1.5))
    levels[m, 0] = c0[m]
    levels[m, 1] = np.clip(c0 + drift, 0, v_max)[m]
    alpha[m, 0] = u(0.2, 0.8)[m]
    start_abs[m] = u(-2.0, 6.0)[m]
    used[m, 0] = True
    # accelerate
    m = k == 1
    a_lo = np.where(rng.random(n) < 0.4, 0.0, fr(0, 0.95))
    a_hi = np.where(rng.random(n) < 0.75, v_max, a_lo + rng.random(n) * (v_max - a_lo))
    levels[m, 0], levels[m, 1] = a_lo[m], a_hi[m]
    alpha[m, 0] = u(0.5, 2.6)[m]
    start_frac[m] = u(-0.8, 0.0)[m]
    start_abs[m] = np.where(rng.random(n) < 0.5, np.nan, u(0.0, 3.5))[m]
    used[m, 0] = True
    # slow and go
    m = k == 2
    s0 = np.where(rng.random(n) < 0.4, v_max, np.maximum(fr(0.25, 1.0), 3.0))
    s1 = np.where(rng.random(n) < 0.2, 0.0, rng.random(n) * np.maximum(s0 - 1.0, 0.0))
    s2 = np.where(rng.random(n) < 0.7, v_max, s1 + rng.random(n) * (v_max - s1))
    levels[m, 0], levels[m, 1], levels[m, 2] = s0[m], s1[m], s2[m]
    alpha[m, 0], alpha[m, 1] = u(0.5, 3.5)[m], u(0.5, 2.6)[m]
    start_frac[m] = u(-0.5, 0.0)[m]
    start_abs[m] = np.where(rng.random(n) < 0.5, np.nan, u(0.0, 2.5))[m]
    gap[m, 1] = u(0.0, 2.5)[m]
    used[m, :2] = True
    # stop (and wait)
    m = k == 3
    levels[m, 0] = np.maximum(fr(0.0, 1.0), 0.5)[m]
    levels[m, 1] = 0.0
    alpha[m, 0] = u(0.8, 4.0)[m]
    start_frac[m] = u(-0.5, 0.0)[m]
    used[m, 0] = True
    # curve
    m = k == 4
    in_curve = m & (rng.random(n) < 0.25)
    hold_v = u(2.5, 10.0)
    c_lo = np.where(in_curve, hold_v, np.maximum(fr(0.3, 1.0), 4.0))
    c_hold = np.minimum(hold_v, c_lo)
    c_out = np.where(rng.random(n) < 0.6, v_max, c_hold + rng.random(n) * (v_max - c_hold))
    levels[m, 0], levels[m, 1], levels[m, 2] = c_lo[m], c_hold[m], c_out[m]
    alpha[m, 0], alpha[m, 1] = u(0.5, 3.0)[m], u(0.5, 2.6)[m]
    start_frac[m] = u(-0.5, 0.0)[m]
    start_abs[m] = np.where(in_curve, -5.0, np.where(rng.random(n) < 0.5, np.nan, u(0.0, 3.0)))[m]
    gap[m, 1] = np.where(in_curve, u(0.5, 4.0) + 5.0, u(0.5, 4.0))[m]
    used[m, :2] = True
    # general
    m = k == 5
    levels[m, 0], levels[m, 1], levels[m, 2] = fr(0, 1)[m], fr(0, 1)[m], fr(0, 1)[m]
    alpha[m, 0], alpha[m, 1] = u(0.3, 3.0)[m], u(0.3, 3.0)[m]
    start_frac[m] = u(-0.5, 0.0)[m]
    start_abs[m] = np.where(rng.random(n) < 0.5, np.nan, u(0.0, 4.0))[m]
    gap[m, 1] = u(0.0, 2.0)[m]
    used[m, :2] = True

    dv = np.diff(levels, axis=1)
    dv[~used] = 0.0
    dur = _ramp_duration(dv, alpha, jerk)
    # a stop must be over by the last knot (5.8 s, so that v(6.3) = 0 exactly): shorten the ramp if
    # needed (harder braking, still <= 4 m/s^2 peak)
    stop = k == 3
    t_stop = STOP_BY_S
    dur[stop, 0] = np.minimum(dur[stop, 0], np.maximum(t_stop / (1 + start_frac[stop]), 1.0))
    ts = np.full((n, N_RAMPS), _FAR_T)
    first = np.where(np.isnan(start_abs), start_frac * dur[:, 0], start_abs)
    stop_room = t_stop - dur[:, 0]
    first = np.where(stop, np.minimum(np.maximum(first, -0.5 * dur[:, 0]), stop_room), first)
    first = np.where(stop, first + rng.random(n) * np.maximum(stop_room - first, 0.0), first)
    ts[:, 0] = first
    for r in range(1, N_RAMPS):
        ts[:, r] = np.where(used[:, r], ts[:, r - 1] + dur[:, r - 1] + gap[:, r], _FAR_T)
    ts[~used] = _FAR_T
    hold = np.stack([ts[:, 0] + dur[:, 0], ts[:, 1]], axis=1)  # the curve's hold (curve kind)
    hold[in_curve, 0] = 0.0
    return _Analytic(levels[:, 0].copy(), ts, dur, dv), hold, in_curve


def _fit(spec: ProfileSpec, prof: _Analytic, v_max: np.ndarray):
    """Least-squares control points with c_0, c_1 fixed by v(0), a(0); returns ctrl, v0, a0."""
    basis = spec.basis
    t_fit = np.arange(0.0, spec.t_end_s + 1e-9, _FIT_DT)
    rows = basis.at(t_fit)[1]  # (T, K) speed rows
    v_fit = prof.v(t_fit)
    v0 = np.clip(prof.v(np.zeros(1))[:, 0], 0.0, None)
    a0 = prof.a(np.zeros(1))[:, 0]
    a0 = np.maximum(a0, -3.0 * v0 / spec.knot_dt_s)  # keeps c_1 >= 0
    fixed = spec.start_control_points(v0, a0)
    rhs = v_fit - fixed @ rows[:, :2].T
    free = rhs @ np.linalg.pinv(rows[:, 2:]).T
    ctrl = np.concatenate([fixed, np.clip(free, 0.0, v_max[:, None])], axis=1)
    # standstill is exact: a control point whose whole support has v = 0 is 0 (a stop stays put)
    u = basis.knots
    still = v_fit <= 1e-9
    for k in range(2, spec.n_ctrl):
        support = (t_fit >= u[k] - 1e-9) & (t_fit <= u[k + 4] + 1e-9)
        ctrl[still[:, support].all(axis=1), k] = 0.0
    return ctrl, v0, a0


def _curves(rng, spec, kind, prof, hold, in_curve, ctrl, v_max):
    """(s_c0, s_c1, v_c) per profile, consistent with the decoded spline (see the module docstring)."""
    n = len(kind)
    basis = spec.basis
    t_f = np.arange(0.0, spec.t_end_s + 1e-9, _FIT_DT)
    rows_s, rows_v = basis.at(t_f)[:2]
    s_f = ctrl @ rows_s.T
    v_f = ctrl @ rows_v.T
    s_end = s_f[:, -1]
    is_curve = kind == 4
    # binding curves over the hold; positions beyond the horizon from the analytic profile
    t_in = np.clip(hold[:, 0], 0.0, None)
    t_out = np.maximum(hold[:, 1], t_in + 0.3)
    sc0 = np.where(in_curve, -rng.uniform(0.0, 20.0, n), _s_at(prof, t_in) + rng.uniform(-0.5, 2.0, n))
    sc1 = np.maximum(_s_at(prof, t_out) + rng.uniform(-2.0, 0.5, n), sc0 + 2.0)
    # loose curves for the other kinds
    loose = ~is_curve & (rng.random(n) < 0.55)
    lc0 = rng.uniform(-10.0, CURVE_FAR_M - 5.0, n)
    lc1 = lc0 + rng.uniform(5.0, 30.0, n)
    s_c0 = np.where(is_curve, sc0, np.where(loose, lc0, CURVE_FAR_M))
    s_c1 = np.where(is_curve, sc1, np.where(loose, lc1, CURVE_FAR_M))
    inside = (s_f >= s_c0[:, None]) & (s_f <= s_c1[:, None])
    v_in = np.where(inside, v_f, 0.0).max(axis=1)
    beyond = s_c0 > s_end  # the curve starts beyond the horizon: cap at least the speed there
    v_in = np.where(beyond, np.maximum(v_in, v_f[:, -1]), v_in)
    v_in = np.where(is_curve, np.maximum(v_in, _v_hold(prof)), v_in)
    cap = np.where(is_curve, v_in + rng.uniform(0.0, 0.3, n), v_in + rng.uniform(0.0, 3.0, n))
    cap = np.maximum(np.minimum(cap, v_max), v_in)
    v_c = np.where(is_curve | loose, cap, v_max)
    return s_c0, s_c1, v_c


def _s_at(prof: _Analytic, t: np.ndarray) -> np.ndarray:
    """Analytic s at one time per profile (N,)."""
    n = len(prof.base)
    r = _ramp_integral(t[:, None], prof.ts, prof.dur)
    r0 = _ramp_integral(np.zeros((n, 1)), prof.ts, prof.dur)
    return prof.base * t + (prof.dv * (r - r0)).sum(axis=1)


def _v_hold(prof: _Analytic) -> np.ndarray:
    return prof.base + prof.dv[:, 0]


def _generate_chunk(rng: np.random.Generator, n: int, spec: ProfileSpec) -> ProfileData:
    kind = rng.choice(len(KINDS), size=n, p=np.asarray(KIND_SHARES) / sum(KIND_SHARES)).astype(np.int8)
    v_max = np.where(rng.random(n) < 0.75, V_MAX_DEFAULT, rng.uniform(8.0, V_MAX_DEFAULT, n))
    prof, hold, in_curve = _draw_profiles(rng, kind, v_max)
    ctrl, v0, a0 = _fit(spec, prof, v_max)
    s_c0, s_c1, v_c = _curves(rng, spec, kind, prof, hold, in_curve, ctrl, v_max)
    full = rng.random(n) < np.where(kind == 3, 0.7, 0.35)
    t_w = np.where(full, spec.t_end_s, rng.uniform(0.5, spec.t_end_s, n))
    rows_s, rows_v = spec.basis.at(t_w)[:2]
    s_w = (ctrl * rows_s).sum(axis=1)
    v_w = (ctrl * rows_v).sum(axis=1)
    dec = spec.basis.decode(ctrl)
    ok = within_bounds(dec["s_m"], dec["v_mps"], v_max, spec.dt_s, DATA_BOUNDS)
    data = ProfileData(ctrl=ctrl.astype(np.float32), v0=v0, a0=a0, t_w=t_w, s_w=s_w, v_w=v_w, v_max=v_max,
                       s_c0=s_c0, s_c1=s_c1, v_c=v_c, kind=kind)
    return data.subset(np.nonzero(ok)[0])


def generate_profiles(n: int, seed: int, spec: ProfileSpec | None = None, chunk: int = 20_000) -> ProfileData:
    """``n`` profiles that all satisfy :data:`DATA_BOUNDS`, deterministic for ``seed``."""
    if n <= 0:
        raise ValueError(f"n must be positive, got {n}")
    spec = spec or ProfileSpec()
    rng = np.random.default_rng(seed)
    parts: list[ProfileData] = []
    have = 0
    while have < n:
        part = _generate_chunk(rng, min(chunk, int((n - have) * 1.15) + 64), spec)
        parts.append(part)
        have += len(part)
    merged = ProfileData(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in _FIELDS})
    return merged.subset(np.arange(n))
