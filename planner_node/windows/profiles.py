"""Analytic speed profiles along a vehicle's path: what a booking promises the vehicle can do.

A profile is piecewise constant acceleration: segment k starts at ``t_s[k]`` (seconds from the
query), position ``u_m[k]`` (progress along the movement, metres from the junction entry) and
speed ``v_mps[k]``, with acceleration ``a_mps2[k]``; the last segment runs on forever at constant
speed. Two families cover every delay a booking can ask for:

- **cruise** (``cruise_profile``): change speed to ``v_c`` at a comfortable rate, hold it until the
  front reaches ``u_go_m`` (the first conflict zone), then accelerate to the junction's cruise
  speed and, once out of the junction, to the road's limit. Its arrival at ``u_go_m`` is later the
  slower ``v_c`` is: the vehicle arrives *at speed* and adapts its speed upstream.
- **stop-and-go** (``stop_profile``): brake to a stop at the stop line, wait until ``t_go_s``, then
  accelerate as above: the last resort, for delays no cruise speed above ``MIN_CRUISE_MPS`` gives.

Arrival times are monotone in ``v_c`` and ``t_go_s``, which is what lets the booking search for
the earliest free window by bisection. Nothing here imports ROS.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import numpy as np

MIN_CRUISE_MPS = 2.0     # slower than this upstream, a vehicle stops at its line and goes later


def _scalar(x) -> bool:
    return isinstance(x, (float, int, np.number)) or np.ndim(x) == 0


@dataclass(frozen=True)
class Limits:
    accel_mps2: float = 1.5      # comfortable acceleration the booking assumes
    decel_mps2: float = 1.5      # comfortable deceleration when slowing upstream
    stop_decel_mps2: float = 3.0  # the hardest braking a booking may ask for (a stop at the line)

    def __post_init__(self) -> None:
        for name in ("accel_mps2", "decel_mps2", "stop_decel_mps2"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"Limits.{name} must be positive and finite, got {v}")


@dataclass(frozen=True, eq=False)
class Profile:
    """Queries at one time or position (a Python or NumPy scalar) go through pure-Python
    arithmetic over the segment lists, the same operations in the same order as the array path,
    so both give the same floats; the booking asks millions of them per run, where NumPy's per-call
    cost on tiny arrays dominated."""

    t_s: np.ndarray
    u_m: np.ndarray
    v_mps: np.ndarray
    a_mps2: np.ndarray
    stops: bool = False          # a stop-and-go profile

    def __post_init__(self) -> None:
        for name in ("t_s", "u_m", "v_mps", "a_mps2"):
            object.__setattr__(self, "_" + name, np.asarray(getattr(self, name), dtype=float).tolist())

    def _seg(self, t: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, len(self.t_s) - 1)

    def _seg1(self, t: float) -> int:
        return min(max(bisect.bisect_right(self._t_s, t) - 1, 0), len(self._t_s) - 1)

    def u_at(self, t_s: np.ndarray | float) -> np.ndarray | float:
        if _scalar(t_s):
            t = float(t_s)
            k = self._seg1(t)
            d = max(t - self._t_s[k], 0.0)
            return self._u_m[k] + self._v_mps[k] * d + 0.5 * self._a_mps2[k] * d * d
        t = np.asarray(t_s, dtype=float)
        k = self._seg(t)
        d = np.maximum(t - self.t_s[k], 0.0)
        return self.u_m[k] + self.v_mps[k] * d + 0.5 * self.a_mps2[k] * d * d

    def v_at(self, t_s: np.ndarray | float) -> np.ndarray | float:
        if _scalar(t_s):
            t = float(t_s)
            k = self._seg1(t)
            return self._v_mps[k] + self._a_mps2[k] * max(t - self._t_s[k], 0.0)
        t = np.asarray(t_s, dtype=float)
        k = self._seg(t)
        return self.v_mps[k] + self.a_mps2[k] * np.maximum(t - self.t_s[k], 0.0)

    def t_at(self, u_m: np.ndarray | float) -> np.ndarray | float:
        """First time the front reaches each ``u_m`` (inf where it never does; 0 where it is there)."""
        if _scalar(u_m):
            return self._t_at1(float(u_m))
        u = np.asarray(u_m, dtype=float)
        k = np.clip(np.searchsorted(self.u_m, u, side="right") - 1, 0, len(self.u_m) - 1)
        du = u - self.u_m[k]
        v, a = self.v_mps[k], self.a_mps2[k]
        with np.errstate(invalid="ignore", divide="ignore"):
            disc = v * v + 2 * a * du
            # a target inside a decelerating segment is reached: a disc below 0 there is rounding
            disc = np.where(k < len(self.u_m) - 1, np.maximum(disc, 0.0), disc)
            root = (-v + np.sqrt(np.maximum(disc, 0.0))) / np.where(a == 0, 1.0, a)
            quad = np.where(disc >= 0, root, np.inf)
            lin = np.where(v > 0, du / np.where(v > 0, v, 1.0), np.inf)
            dt = np.where(np.abs(a) > 1e-12, quad, lin)
        out = np.where(du <= 0, self.t_s[k], self.t_s[k] + dt)
        return np.where(u <= self.u_m[0], 0.0, out)

    def _t_at1(self, u: float) -> float:
        us = self._u_m
        if u <= us[0]:
            return 0.0
        k = min(max(bisect.bisect_right(us, u) - 1, 0), len(us) - 1)
        du = u - us[k]
        if du <= 0:
            return self._t_s[k]
        v, a = self._v_mps[k], self._a_mps2[k]
        if abs(a) > 1e-12:
            disc = v * v + 2 * a * du
            if k < len(us) - 1:
                disc = max(disc, 0.0)
            dt = (-v + math.sqrt(disc)) / a if disc >= 0 else math.inf
        else:
            dt = du / v if v > 0 else math.inf
        return self._t_s[k] + dt


class _Builder:
    def __init__(self, u0: float, v0: float) -> None:
        self.t, self.u, self.v, self.a = [0.0], [u0], [v0], []

    def ramp(self, v_to: float, rate: float) -> None:
        """Change speed to ``v_to`` at ``rate`` (a positive magnitude)."""
        v = self.v[-1]
        if abs(v_to - v) < 1e-9:
            return
        a = rate if v_to > v else -rate
        dt = abs(v_to - v) / rate
        self._push(a, dt)

    def ramp_until(self, v_to: float, rate: float, u_end: float) -> None:
        """Ramp towards ``v_to`` but stop the segment at ``u_end`` if that comes first."""
        v, u = self.v[-1], self.u[-1]
        if u_end <= u or abs(v_to - v) < 1e-9:
            return
        a = rate if v_to > v else -rate
        dt = abs(v_to - v) / rate
        d = v * dt + 0.5 * a * dt * dt
        if d > u_end - u:
            disc = v * v + 2 * a * (u_end - u)
            dt = (-v + math.sqrt(max(disc, 0.0))) / a if disc >= 0 else abs(v / a)
        self._push(a, dt)

    def cruise_until(self, u_end: float) -> None:
        v, u = self.v[-1], self.u[-1]
        if u_end <= u or v <= 0:
            return
        self._push(0.0, (u_end - u) / v)

    def wait_until(self, t_end: float) -> None:
        if t_end > self.t[-1]:
            self._push(0.0, t_end - self.t[-1])

    def _push(self, a: float, dt: float) -> None:
        if dt <= 0:
            return
        v, u = self.v[-1], self.u[-1]
        self.a.append(a)
        self.t.append(self.t[-1] + dt)
        self.u.append(u + v * dt + 0.5 * a * dt * dt)
        self.v.append(max(0.0, v + a * dt))

    def done(self, stops: bool = False) -> Profile:
        self.a.append(0.0)
        return Profile(np.array(self.t), np.array(self.u), np.array(self.v), np.array(self.a), stops)


def _finish(b: _Builder, u_exit_m: float, v_x: float, v_lim: float, lim: Limits) -> None:
    """From where the builder is: accelerate (or slow) to the junction speed until the exit, then to
    the road's limit."""
    if b.u[-1] < u_exit_m:
        if b.v[-1] > v_x:
            b.ramp_until(v_x, lim.decel_mps2, u_exit_m)
        else:
            b.ramp_until(v_x, lim.accel_mps2, u_exit_m)
        b.cruise_until(u_exit_m)
    b.ramp(v_lim, lim.accel_mps2)


def _approach(u0_m: float, v0_mps: float, v_c_mps: float, u_go_m: float, v_x_mps: float, v_lim_mps: float,
              lim: Limits) -> _Builder:
    v0 = max(v0_mps, 0.0)
    v_a = min(v_c_mps, v_lim_mps)
    b = _Builder(u0_m, v0)
    dist = u_go_m - u0_m
    if dist > 0:
        if v_a > v_x_mps:
            a, d = lim.accel_mps2, lim.decel_mps2
            # the fastest speed from which a comfortable brake to v_x still fits before u_go
            v_peak = math.sqrt(max(0.0, (2 * a * d * dist + d * v0 * v0 + a * v_x_mps * v_x_mps) / (a + d)))
            v_a = max(min(v_a, v_peak), v_x_mps)
        rate = lim.accel_mps2 if v_a > v0 else lim.decel_mps2
        b.ramp_until(v_a, rate, u_go_m)
        if v_a > v_x_mps:
            b.cruise_until(u_go_m - (b.v[-1] ** 2 - v_x_mps ** 2) / (2 * lim.decel_mps2))
            b.ramp_until(v_x_mps, lim.decel_mps2, u_go_m)
        b.cruise_until(u_go_m)
    return b


def cruise_arrival_s(u0_m: float, v0_mps: float, v_c_mps: float, u_go_m: float, v_x_mps: float,
                     v_lim_mps: float, lim: Limits) -> float:
    """When ``cruise_profile`` with these arguments reaches ``u_go_m`` (0 when it is there), without
    building the profile (the booking's bisection calls this many times)."""
    b = _approach(u0_m, v0_mps, v_c_mps, u_go_m, v_x_mps, v_lim_mps, lim)
    return b.t[-1] if b.u[-1] >= u_go_m - 1e-6 or u0_m >= u_go_m else math.inf


def cruise_profile(u0_m: float, v0_mps: float, v_c_mps: float, u_go_m: float, u_exit_m: float,
                   v_x_mps: float, v_lim_mps: float, lim: Limits) -> Profile:
    """See the module docstring. ``v_x_mps``: the junction speed (curve cap) between ``u_go_m`` and
    ``u_exit_m``. An approach speed ``v_c_mps`` above it is braked to it just before ``u_go_m``
    (as far as the distance left allows), one below it accelerates to it from ``u_go_m`` on."""
    b = _approach(u0_m, v0_mps, v_c_mps, u_go_m, v_x_mps, v_lim_mps, lim)
    _finish(b, u_exit_m, v_x_mps, v_lim_mps, lim)
    return b.done()


def stop_distance_m(v_mps: float, decel_mps2: float) -> float:
    return max(v_mps, 0.0) ** 2 / (2 * decel_mps2)


def stop_profile(u0_m: float, v0_mps: float, u_stop_m: float, t_go_s: float, u_exit_m: float,
                 v_x_mps: float, v_lim_mps: float, lim: Limits) -> Profile:
    """Brake to a stop at ``u_stop_m`` (at the rate that does it, at most ``stop_decel_mps2``;
    approaching at up to the cruise speed first when it is far), wait until ``t_go_s``, go."""
    v0 = max(v0_mps, 0.0)
    b = _Builder(u0_m, v0)
    dist = u_stop_m - u0_m
    if dist > 0.05:
        v_app = min(v_x_mps, v_lim_mps)
        # approach at most at a speed from which a comfortable stop fits into the distance
        v_peak = math.sqrt(max(0.0, (2 * lim.accel_mps2 * lim.decel_mps2 * dist + lim.decel_mps2 * v0 * v0)
                               / (lim.accel_mps2 + lim.decel_mps2)))
        v_app = min(v_app, max(v_peak, 0.0))
        if v_app > v0 + 1e-6:
            b.ramp(v_app, lim.accel_mps2)
        d_stop = stop_distance_m(b.v[-1], lim.decel_mps2)
        b.cruise_until(u_stop_m - d_stop)
        rest = u_stop_m - b.u[-1]
        v = b.v[-1]
        rate = lim.stop_decel_mps2
        if rest > 1e-6:
            rate = min(max(v * v / (2 * rest), lim.decel_mps2), lim.stop_decel_mps2)
        b.ramp(0.0, rate)
    elif v0 > 0:
        b.ramp(0.0, lim.stop_decel_mps2)
    b.wait_until(t_go_s)
    _finish(b, u_exit_m, v_x_mps, v_lim_mps, lim)
    return b.done(stops=True)
