"""Pure checks of one VehicleCommand before the session applies it. No SUMO, no ROS.

A command names the step it is for: the step about to be simulated (``completed steps + 1``). Its
target must be finite, for a vehicle that is active now, inside the map bounds plus a margin, and
reachable from the vehicle's current position within one step (speed limit plus a margin, times a
tolerance factor). A vehicle takes one command per step: once one was applied, any other for it
in that step is a duplicate. Each rejection has a stable reason code so that callers can count them.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Collection
from dataclasses import dataclass, field

from dsip_ros.types import MODE_SUMO, MODE_TRAJECTORY, VehicleCommand

# reason codes (stable: counted in metrics and logs)
REASON_NONFINITE = "non_finite"
REASON_UNKNOWN_VEHICLE = "unknown_vehicle"
REASON_DEPARTED_VEHICLE = "departed_vehicle"
REASON_OFF_MAP = "off_map"
REASON_IMPOSSIBLE_JUMP = "impossible_jump"
REASON_WRONG_STEP = "wrong_step"
REASON_BAD_MODE = "bad_mode"
REASON_SUMO_REFUSED = "sumo_refused"   # passed these checks, but SUMO raised on it
REASON_DUPLICATE = "duplicate_command"  # the vehicle already got a command applied for this step
REASONS = (REASON_NONFINITE, REASON_UNKNOWN_VEHICLE, REASON_DEPARTED_VEHICLE, REASON_OFF_MAP,
           REASON_IMPOSSIBLE_JUMP, REASON_WRONG_STEP, REASON_BAD_MODE, REASON_SUMO_REFUSED,
           REASON_DUPLICATE)


@dataclass(frozen=True)
class ValidationLimits:
    bounds_m: tuple[float, float, float, float]   # min_x, min_y, max_x, max_y of the map
    speed_limit_mps: float
    step_length_s: float
    bounds_margin_m: float = 5.0
    speed_margin_mps: float = 5.0
    jump_factor: float = 3.0

    def __post_init__(self) -> None:
        min_x, min_y, max_x, max_y = self.bounds_m
        if not all(math.isfinite(v) for v in self.bounds_m) or min_x >= max_x or min_y >= max_y:
            raise ValueError(f"bounds must be finite with min < max, got {self.bounds_m}")
        for name in ("speed_limit_mps", "step_length_s", "jump_factor"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be a positive finite number, got {value}")
        for name in ("bounds_margin_m", "speed_margin_mps"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be >= 0, got {value}")

    @property
    def max_step_displacement_m(self) -> float:
        return (self.speed_limit_mps + self.speed_margin_mps) * self.step_length_s * self.jump_factor


@dataclass(frozen=True)
class Verdict:
    accepted: bool
    reason: str = ""
    detail: str = ""


ACCEPT = Verdict(True)


def validate_command(
    cmd: VehicleCommand,
    *,
    expected_step: int,
    positions_m: dict[str, tuple[float, float]],
    departed_ids: frozenset[str] | set[str],
    limits: ValidationLimits,
    commanded_ids: Collection[str] = frozenset(),
) -> Verdict:
    """Check ``cmd`` against the current state: ``positions_m`` of the active vehicles, the ids that
    have already left (``departed_ids``, i.e. arrived), the step the session will simulate next,
    and the vehicles that already got a command applied for that step (``commanded_ids``).
    """
    vid = cmd.vehicle_id
    if cmd.mode not in (MODE_TRAJECTORY, MODE_SUMO):
        return Verdict(False, REASON_BAD_MODE, f"mode {cmd.mode} is neither TRAJECTORY nor SUMO")
    if vid not in positions_m:
        if vid in departed_ids:
            return Verdict(False, REASON_DEPARTED_VEHICLE, f"vehicle {vid!r} has already left the network")
        return Verdict(False, REASON_UNKNOWN_VEHICLE, f"vehicle {vid!r} is not active")
    if cmd.step != expected_step:
        return Verdict(False, REASON_WRONG_STEP, f"command for step {cmd.step}, expected {expected_step}")
    if vid in commanded_ids:
        return Verdict(False, REASON_DUPLICATE, f"vehicle {vid!r} already has a command for step {cmd.step}")
    if cmd.mode == MODE_SUMO:
        return ACCEPT
    values = (cmd.x_m, cmd.y_m)
    optional = tuple(v for v in (cmd.heading_rad, cmd.speed_mps) if not math.isnan(v))
    if not all(math.isfinite(v) for v in values + optional):
        return Verdict(False, REASON_NONFINITE,
                       f"target ({cmd.x_m}, {cmd.y_m}, heading {cmd.heading_rad}, speed {cmd.speed_mps})")
    min_x, min_y, max_x, max_y = limits.bounds_m
    m = limits.bounds_margin_m
    if not (min_x - m <= cmd.x_m <= max_x + m and min_y - m <= cmd.y_m <= max_y + m):
        return Verdict(False, REASON_OFF_MAP,
                       f"target ({cmd.x_m:.2f}, {cmd.y_m:.2f}) outside {limits.bounds_m}")
    x0, y0 = positions_m[vid]
    jump = math.hypot(cmd.x_m - x0, cmd.y_m - y0)
    if jump > limits.max_step_displacement_m:
        return Verdict(False, REASON_IMPOSSIBLE_JUMP,
                       f"jump of {jump:.2f} m in one step (at most {limits.max_step_displacement_m:.2f} m)")
    return ACCEPT


@dataclass
class RejectionCounter:
    """Counts rejections by reason (the one mutable helper; owned by the session)."""

    by_reason: Counter = field(default_factory=Counter)

    def add(self, reason: str) -> None:
        self.by_reason[reason] += 1

    @property
    def total(self) -> int:
        return sum(self.by_reason.values())

    def as_dict(self) -> dict[str, int]:
        return {r: int(self.by_reason.get(r, 0)) for r in REASONS}
