"""PlannerConfig: every planner setting, one frozen flat dataclass (the ROS parameters of dsip-planner).

The node declares one ROS parameter per field (same name, same default) and builds the config right
after declaring them; sub-settings of the pure modules are derived from it by the methods below.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

from dsip_ros.config import with_close_matches, without_standard_params
from planner_node.coordination.cbs import CbsSettings
from planner_node.coordination.conflicts import FootprintModel
from planner_node.intake.confirmation import ConfirmationSettings
from planner_node.safety.fallback import FallbackProfiles
from planner_node.safety.yielding import FollowLimits
from planner_node.windows.booking import WindowSettings
from planner_node.windows.zones import ZoneSettings

_KIND_TEXT = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


@dataclass(frozen=True)
class PlannerConfig:
    # planning cadence and horizon
    plan_every_steps: int = 4
    # the plan starts this many steps after the states it is planned from, each vehicle predicted
    # to then along its last trajectory (planner_node/intake/lead.py): in realtime the simulation goes on
    # during the query. 0: at the states' own step (lockstep, where the simulation waits)
    lead_steps: int = 0
    horizon_points: int = 64           # points per trajectory incl. point 0 (64 x 0.1 s = 6.3 s ahead)
    time_step_s: float = 0.1
    # coordination: space-time windows on the conflict zones, booked upstream (planner_node/windows)
    window_margin_s: float = 0.15      # free time between two windows on one zone
    window_headway_s: float = 1.2      # a lane follower enters this long after its leader
    window_policy: str = "fcfs"        # "fcfs" (first come, first served) or "batch" (platoons first)
    # samples (planner_node/sampling): the window-conditioned speed-profile prior
    profile_checkpoint: str = ""       # "" = the shipped planner_node/models/profile_prior.pt
    denoise_steps: int = 5
    seed: int = 0
    torch_threads: int = 1             # 1 is far more robust than 2 on a shared 2-core box
    retry_samples: int = 4             # samples per vehicle when its first one is not valid
    keep_max_queries: int = 3          # a verified trajectory is kept (shifted) this many queries
    keep_tolerance_m: float = 0.05     # ... while the vehicle is this close to it
    use_cbs: bool = True
    cbs_budget_s: float = 0.25
    # the deadline planner.json counts overruns against (deadline_overruns; 0: none); dsip run sets
    # it in realtime. The CBS search itself is bounded by cbs_budget_s and cbs_max_expansions
    query_deadline_s: float = 0.35
    cbs_deterministic: bool = False    # True: no wall-clock budget, only cbs_max_expansions (reproducible)
    cbs_max_expansions: int = 16
    cbs_window_steps: int = 3
    cbs_window_after_steps: int = 10
    cbs_max_disks_per_vehicle: int = 64
    # footprint / safety
    clearance_m: float = 1.5
    safety_margin_m: float = 0.1
    disks_per_vehicle: int = 3
    # sample validation (anything failing goes to the fallback)
    max_lane_deviation_m: float = 2.5
    max_speed_margin_mps: float = 0.5
    max_accel_mps2: float = 5.0        # |dv/dt| over 0.3 s windows
    max_step_accel_mps2: float = 8.0   # |dv/dt| between consecutive 0.1 s steps (abrupt: > 9)
    # fallback
    fallback_max_decel_mps2: float = 4.5
    fallback_emergency_decel_mps2: float = 8.0
    follow_fallback: bool = True       # car-following along the path before the stop ladder (yielding.py)
    follow_buffer_m: float = 0.5       # spacing kept behind a blocker on top of the footprint gap
    follow_max_decel_mps2: float = 6.0  # per-step braking floor of the car-following profile
    protect_uncommitted: bool = True   # every uncommitted vehicle's hardest stop is an obstacle in the walk
    leader_stop_check: bool = True     # a follower's plan leaves it able to stop behind its leader next query
    slow_obstacle_mps: float = 2.0     # protect_uncommitted=false: only those this slow are obstacles
    promotions_per_vehicle: float = 0.5  # fallback promotions per planned vehicle and query (at least 12)
    # path confirmation
    map_margin_m: float = 5.0
    lane_tolerance_m: float = 1.5
    # output
    out_dir: str = ""                  # when set, the planner writes out_dir/planner.json at exit

    def __post_init__(self) -> None:
        if self.plan_every_steps < 1:
            raise ValueError(f"plan_every_steps must be >= 1, got {self.plan_every_steps}")
        if self.horizon_points < 8:
            raise ValueError(f"horizon_points must be >= 8, got {self.horizon_points}")
        if not 0 <= self.lead_steps <= self.horizon_points // 4:
            raise ValueError(f"lead_steps must be between 0 and {self.horizon_points // 4} (a quarter of the "
                             f"horizon), got {self.lead_steps}")
        for name in ("time_step_s", "cbs_budget_s", "max_lane_deviation_m", "max_accel_mps2",
                     "max_step_accel_mps2"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0 and math.isfinite(v)):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if not 0 < self.fallback_max_decel_mps2 <= self.fallback_emergency_decel_mps2 <= 9.0:
            raise ValueError(
                "need 0 < fallback_max_decel_mps2 <= fallback_emergency_decel_mps2 <= 9 m/s^2, got "
                f"{self.fallback_max_decel_mps2} and {self.fallback_emergency_decel_mps2}"
            )
        if not (math.isfinite(self.query_deadline_s) and self.query_deadline_s >= 0):
            raise ValueError(f"query_deadline_s must be >= 0 (0 turns the deadline off), got "
                             f"{self.query_deadline_s!r}")
        if self.denoise_steps < 1 or self.torch_threads < 1:
            raise ValueError("denoise_steps and torch_threads must be >= 1")
        if not (self.promotions_per_vehicle >= 0 and math.isfinite(self.promotions_per_vehicle)):
            raise ValueError(
                f"promotions_per_vehicle must be finite and >= 0, got {self.promotions_per_vehicle}")
        # the sub-settings validate themselves
        self.follow_limits()
        self.footprint()
        self.cbs()
        self.fallback_profiles()
        self.confirmation()
        self.zone_settings()
        self.window_settings()

    @property
    def horizon_s(self) -> float:
        return (self.horizon_points - 1) * self.time_step_s

    def footprint(self) -> FootprintModel:
        return FootprintModel(clearance_m=self.clearance_m, margin_m=self.safety_margin_m,
                              disks_per_vehicle=self.disks_per_vehicle)

    def cbs(self) -> CbsSettings:
        return CbsSettings(budget_s=math.inf if self.cbs_deterministic else self.cbs_budget_s,
                           max_expansions=self.cbs_max_expansions,
                           window_steps=self.cbs_window_steps, window_after_steps=self.cbs_window_after_steps,
                           max_disks_per_vehicle=self.cbs_max_disks_per_vehicle)

    def fallback_profiles(self) -> FallbackProfiles:
        top = self.fallback_max_decel_mps2
        stops = tuple(sorted({round(top * f, 2) for f in (0.33, 0.67, 1.0)}))
        emergency = () if self.fallback_emergency_decel_mps2 <= top else (self.fallback_emergency_decel_mps2,)
        return FallbackProfiles(stop_decels_mps2=stops, emergency_decels_mps2=emergency)

    def follow_limits(self) -> FollowLimits:
        return FollowLimits(decel_mps2=self.fallback_max_decel_mps2,
                            max_decel_mps2=self.follow_max_decel_mps2, buffer_m=self.follow_buffer_m)

    def zone_settings(self) -> ZoneSettings:
        return ZoneSettings(gap_m=self.clearance_m + self.safety_margin_m)

    def window_settings(self) -> WindowSettings:
        return WindowSettings(margin_s=self.window_margin_s, headway_s=self.window_headway_s,
                              policy=self.window_policy)

    def max_total_promotions(self, n_vehicles: int) -> int:
        return max(12, round(self.promotions_per_vehicle * n_vehicles))

    def confirmation(self) -> ConfirmationSettings:
        return ConfirmationSettings(map_margin_m=self.map_margin_m, lane_tolerance_m=self.lane_tolerance_m)

    @classmethod
    def field_defaults(cls) -> list[tuple[str, object]]:
        """(name, default) of every field, for declaring ROS parameters."""
        return [(f.name, f.default) for f in dataclasses.fields(cls)]

    @classmethod
    def from_params(cls, values: Mapping[str, object]) -> PlannerConfig:
        """The config of the given parameter values (the others keep their defaults).

        Raises ValueError naming every name that is not a setting (with the closest ones; the ROS
        parameters every node has are skipped: ``dsip_ros.config.without_standard_params``), a value
        whose type does not fit its setting (an integer is accepted for a float setting, nothing
        else is converted), and then whatever the config's own validation rejects."""
        defaults = dict(cls.field_defaults())
        given = without_standard_params(values)
        unknown = sorted(set(given) - set(defaults))
        if unknown:
            raise ValueError(f"unknown planner parameter{'s' if len(unknown) > 1 else ''} "
                             f"{with_close_matches(unknown, defaults)}; the settings are the fields of "
                             "planner_node.config.PlannerConfig (docs/planner.md, \"Node, parameters, "
                             "outputs\")")
        typed = {}
        for name, value in given.items():
            kind = type(defaults[name])
            if kind is float and isinstance(value, int) and not isinstance(value, bool):
                value = float(value)
            if type(value) is not kind:
                raise ValueError(f"planner parameter {name} takes {_KIND_TEXT[kind]} (default "
                                 f"{defaults[name]!r}), got {value!r}")
            typed[name] = value
        return cls(**typed)

    def replace(self, **changes: object) -> PlannerConfig:
        return dataclasses.replace(self, **changes)
