"""The speeds a plan starts from: each vehicle's displacement over the last step (eq. 23).

SUMO clamps the speed it reports for a vehicle moved by moveToXY to the lane's speed (e.g. 6.6 m/s
on a turn lane), which would make the plan start with a jump; what the executor really did is the
displacement between the states of the step before a planning step and the planning step's own.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from dsip_ros import types as t

MAX_SPEED_MPS = 30.0        # a displacement faster than this is a jump (a teleport), not a speed


class DisplacementSpeeds:
    """``note(step, positions)`` for EVERY states message; ``apply(snapshot)`` to the planning step's
    states: each vehicle's speed from its displacement since the step before, when that step was
    noted (else the reported speeds)."""

    def __init__(self) -> None:
        self._last: tuple[int, dict[str, tuple[float, float]]] | None = None

    def note(self, step: int, positions: dict[str, tuple[float, float]]) -> None:
        self._last = (step, positions)

    def apply(self, snapshot: t.StateSnapshot) -> t.StateSnapshot:
        if self._last is None or self._last[0] != snapshot.step - 1:
            return snapshot
        prev = self._last[1]
        dt = snapshot.step_length_s
        out = []
        for v in snapshot.vehicles:
            p = prev.get(v.id)
            if p is not None and dt > 0 and np.isfinite(v.x_m) and np.isfinite(v.y_m):
                sp = float(np.hypot(v.x_m - p[0], v.y_m - p[1]) / dt)
                if np.isfinite(sp) and sp <= MAX_SPEED_MPS:
                    v = dataclasses.replace(v, speed_mps=sp)
            out.append(v)
        return dataclasses.replace(snapshot, vehicles=tuple(out))
