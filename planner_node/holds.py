"""Approaching a hold line late: free horizon goals and a stopping tail spliced onto the sample.

A vehicle not admitted to the junction (``planner_node.reservation``) must not pass its hold line
within a query. Capping its horizon goal at the line (the default) draws its sample towards
stopping there at the end of the 6.3 s horizon, so a vehicle 80 m away starts braking gently at
once, where a driver would keep going until the braking point and often find the phase changed by
then. With ``hold_splice`` a vehicle still far from its braking point keeps its free goal; its
sample (which then runs past the line) keeps its own motion up to the last step from which it can
still stop at the line at ``decel_mps2``, and from there it brakes to a stop at the line. The
published trajectory therefore stops at the line (so an executor that gets no further plan stops
there too), and the part that is executed before the next query (0.4 s) is the sample itself,
because the splice begins at least ``min_keep_steps`` in. Pure numpy, no ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner_node import yielding
from planner_node.fallback import points_along


@dataclass(frozen=True)
class SpliceSettings:
    decel_mps2: float = 2.0        # the tail's braking; a goal is capped once this is needed soon
    lead_s: float = 1.0            # ... within this time at the current speed
    margin_m: float = 5.0
    min_keep_steps: int = 8        # the sample's own motion kept at least this long (two queries)
    slow_mps: float = 2.0          # slower vehicles (starting from a queue) keep the capped goal

    def __post_init__(self) -> None:
        if not (0 < self.decel_mps2 <= 4.5):
            raise ValueError(f"hold splice deceleration must be in (0, 4.5] m/s^2, got {self.decel_mps2}")
        if self.lead_s < 0 or self.margin_m < 0 or self.min_keep_steps < 1:
            raise ValueError("hold splice lead_s and margin_m must be >= 0 and min_keep_steps >= 1")
        if not (self.slow_mps >= 0 and math.isfinite(self.slow_mps)):
            raise ValueError(f"hold splice slow_mps must be finite and >= 0, got {self.slow_mps}")


def cap_needed(hold_m: np.ndarray, speed_mps: np.ndarray, settings: SpliceSettings) -> np.ndarray:
    """(n,) bool: vehicles close enough to their hold line that their goal is capped there (those
    with no line: False)."""
    v = np.maximum(np.asarray(speed_mps, dtype=float), 0.0)
    reach = v * v / (2 * settings.decel_mps2) + v * settings.lead_s + settings.margin_m
    hold = np.asarray(hold_m, dtype=float)
    return np.isfinite(hold) & ((hold <= reach) | (v < settings.slow_mps))


def splice_stops(xy: np.ndarray, paths: list[np.ndarray], hold_m: np.ndarray, dt_s: float,
                 settings: SpliceSettings) -> tuple[np.ndarray, np.ndarray]:
    """Samples ``xy`` (n, T, 2) with a stopping tail where they run past their hold line.

    ``paths``: each vehicle's reference path from its position (1 m points); ``hold_m`` (n,): the
    line's arc length along it (``inf``: none). A sample that ends past its line keeps its points
    up to the last step k from which a stop at the line needs at most ``decel_mps2``; after k it
    brakes uniformly to rest at the line. Returns (new xy, spliced mask); a sample whose k would
    be earlier than ``min_keep_steps`` is left as it is (the walk then rejects it for passing its
    line).
    """
    out = np.array(xy, dtype=float)
    n, t = out.shape[:2]
    spliced = np.zeros(n, dtype=bool)
    hold = np.asarray(hold_m, dtype=float)
    for b in np.nonzero(np.isfinite(hold))[0]:
        path = np.asarray(paths[b], dtype=float)
        cum = yielding.arc_lengths(path)
        s_abs = yielding.project(path, cum, out[b])[0]
        s0 = float(s_abs[0])
        s = np.maximum.accumulate(s_abs - s0)                    # along the path from the start
        if s[-1] <= hold[b] or t < 2:
            continue
        v = np.concatenate([[0.0], np.diff(s)]) / dt_s
        v[0] = v[1]
        room = hold[b] - s
        ok = (room > 0) & (v * v <= 2 * settings.decel_mps2 * np.maximum(room, 0.0))
        bad = np.nonzero(~ok)[0]
        k = (bad[0] - 1) if bad.size else t - 1
        if k < settings.min_keep_steps:
            continue
        vk, rk = v[k], max(room[k], 0.0)
        a = vk * vk / (2 * rk) if rk > 1e-9 else 0.0
        tau = np.arange(1, t - k) * dt_s
        if a > 0:
            tau = np.minimum(tau, vk / a)
            tail = s[k] + vk * tau - 0.5 * a * tau * tau
        else:
            tail = np.full(len(tau), s[k])
        shift = out[b, 0] - points_along(path, np.array([s0]))[0]
        out[b, k + 1:] = points_along(path, s0 + np.minimum(tail, hold[b])) + shift
        spliced[b] = True
    return out, spliced
