"""Means and 95 % confidence intervals over seeds (Student's t), without scipy.

``t_quantile(p, df)`` inverts the t distribution's CDF, computed from the regularised incomplete
beta function (a continued fraction, as in Numerical Recipes' ``betacf``), by bisection; it
matches the printed tables to their four decimals (t_0.975: 12.706 at 1 degree of freedom,
2.262 at 9, 2.045 at 29). A single value has no interval (``half_width`` None).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

CONFIDENCE = 0.95


def _betacf(a: float, b: float, x: float) -> float:
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 400):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """The regularised incomplete beta function I_x(a, b)."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    front = math.exp(math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b)
                     + a * math.log(x) + b * math.log1p(-x))
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, 1.0 - x) / b


def t_cdf(t: float, df: float) -> float:
    """P(T <= t) for Student's t with ``df`` degrees of freedom."""
    tail = 0.5 * betainc(df / 2.0, 0.5, df / (df + t * t))
    return 1.0 - tail if t >= 0 else tail


def t_quantile(p: float, df: float) -> float:
    """The t with P(T <= t) = p (0 < p < 1), by bisection to 1e-12."""
    if not 0.0 < p < 1.0 or df <= 0:
        raise ValueError(f"t_quantile needs 0 < p < 1 and df > 0, got p={p}, df={df}")
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if t_cdf(mid, df) < p:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12:
            break
    return 0.5 * (lo + hi)


@dataclass(frozen=True)
class Estimate:
    """A mean over ``n`` values with the half-width of its confidence interval (None for n < 2)."""

    mean: float
    half_width: float | None
    n: int

    @property
    def low(self) -> float | None:
        return None if self.half_width is None else self.mean - self.half_width

    @property
    def high(self) -> float | None:
        return None if self.half_width is None else self.mean + self.half_width

    def text(self, fmt: str = "{:.2f}") -> str:
        if self.n == 0 or math.isnan(self.mean):
            return "-"
        if self.half_width is None:
            return fmt.format(self.mean) + " (n=1, no CI)"
        return fmt.format(self.mean) + " ± " + fmt.format(self.half_width)


def mean_ci(values: Sequence[float], confidence: float = CONFIDENCE) -> Estimate:
    """Mean and t-interval half-width ``t_{(1+c)/2, n-1} * s / sqrt(n)`` (s the sample SD)."""
    xs = [float(v) for v in values if v is not None and not math.isnan(float(v))]
    n = len(xs)
    if n == 0:
        return Estimate(math.nan, None, 0)
    mean = math.fsum(xs) / n
    if n < 2:
        return Estimate(mean, None, n)
    var = math.fsum((x - mean) ** 2 for x in xs) / (n - 1)
    return Estimate(mean, t_quantile((1 + confidence) / 2, n - 1) * math.sqrt(var / n), n)


@dataclass(frozen=True)
class Difference(Estimate):
    """A controller minus the baseline: ``paired`` (by seed, n pairs) or, with no seed in common,
    Welch's difference of the two means (n = the smaller sample)."""

    paired: bool = True


def paired_difference(a: dict[int, float], b: dict[int, float],
                      confidence: float = CONFIDENCE) -> Difference:
    """``a - b`` over the seeds both have (paired t-interval); with none in common, Welch's."""
    common = sorted(set(a) & set(b))
    if common:
        e = mean_ci([a[s] - b[s] for s in common], confidence)
        return Difference(e.mean, e.half_width, e.n, paired=True)
    ea, eb = mean_ci(list(a.values()), confidence), mean_ci(list(b.values()), confidence)
    if ea.n == 0 or eb.n == 0:
        return Difference(math.nan, None, 0, paired=False)
    mean = ea.mean - eb.mean
    if ea.n < 2 or eb.n < 2:
        return Difference(mean, None, min(ea.n, eb.n), paired=False)
    va = math.fsum((x - ea.mean) ** 2 for x in a.values()) / (ea.n - 1) / ea.n
    vb = math.fsum((x - eb.mean) ** 2 for x in b.values()) / (eb.n - 1) / eb.n
    if va + vb == 0:
        return Difference(mean, 0.0, min(ea.n, eb.n), paired=False)
    df = (va + vb) ** 2 / (va**2 / (ea.n - 1) + vb**2 / (eb.n - 1))
    return Difference(mean, t_quantile((1 + confidence) / 2, df) * math.sqrt(va + vb), min(ea.n, eb.n),
                      paired=False)
