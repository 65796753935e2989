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
from planner_node.cbs import CbsSettings
from planner_node.confirmation import ConfirmationSettings
from planner_node.conflicts import FootprintModel
from planner_node.fallback import FallbackProfiles
from planner_node.holds import SpliceSettings
from planner_node.phases import PhaseSettings
from planner_node.reservation import ReservationSettings
from planner_node.windows.booking import WindowSettings
from planner_node.yielding import FollowLimits

LOW_LEVEL_KINDS = ("diffusion", "guidance_only")
COORDINATIONS = ("windows", "phases")
_KIND_TEXT = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}


@dataclass(frozen=True)
class PlannerConfig:
    # planning cadence and horizon
    plan_every_steps: int = 4
    # the plan starts this many steps after the states it is planned from, each vehicle predicted
    # to then along its last trajectory (planner_node/lead.py): in realtime the simulation goes on
    # during the query. 0: at the states' own step (lockstep, where the simulation waits)
    lead_steps: int = 0
    horizon_points: int = 64           # points per trajectory incl. point 0 (64 x 0.1 s = 6.3 s ahead)
    time_step_s: float = 0.1
    # coordination: "windows" (space-time windows on the conflict zones, booked upstream:
    # planner_node/windows) or "phases" (stop-line admissions batched by phases: reservation.py,
    # phases.py; the dsip-phases variant)
    coordination: str = "windows"
    window_margin_s: float = 0.15      # windows: free time between two windows on one zone
    window_headway_s: float = 1.2      # windows: a lane follower enters this long after its leader
    window_policy: str = "fcfs"        # windows: "fcfs" (first come, first served) or "batch" (platoons first)
    retry_samples: int = 4             # windows: samples per vehicle when its first one is not valid
    keep_max_queries: int = 3          # windows: a verified trajectory is kept (shifted) this many queries
    keep_tolerance_m: float = 0.05     # windows: ... while the vehicle is this close to it
    profile_checkpoint: str = ""       # windows: "" = the shipped planner_node/models/profile_prior.pt
    use_cbs: bool = True
    cbs_budget_s: float = 0.25
    query_deadline_s: float = 0.35     # CBS stops early enough for the walk to end by then (0: off)
    cbs_deterministic: bool = False    # True: no wall-clock budget, only cbs_max_expansions (reproducible)
    cbs_max_expansions: int = 16
    cbs_window_steps: int = 3
    cbs_window_after_steps: int = 10
    cbs_max_disks_per_vehicle: int = 64
    # footprint / safety
    clearance_m: float = 1.5
    safety_margin_m: float = 0.1
    disks_per_vehicle: int = 3
    # samples: refinement onto the lane with feasible accelerations (planner_node/refine.py)
    refine_samples: bool = True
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
    start_assist_mps: float = 2.0      # slower (or admitted): a sample slower than following yields (<0: off)
    # start assist also on movements that cross no other (right turns on their own lane), which no
    # reservation ever admits (False: as in sessions 3-11)
    assist_free_movements: bool = True
    reservation: bool = True           # conflict-zone reservations, first come first served (reservation.py)
    enter_clear: bool = False          # reservations: enter the junction only once every zone ahead is clear
    phases: bool = True                # reservations: admit compatible movements together (phases.py)
    hold_splice: bool = False          # reservations: free goals far from a hold line, stop tail spliced on
    hold_splice_slow_mps: float = 2.0  # hold_splice: vehicles slower than this keep the capped goal
    phase_min_green_s: float = 4.0     # phases: a phase is kept at least this long ...
    phase_max_green_s: float = 20.0    # ... and ended after this when another movement has demand
    phase_demand_range_m: float = 60.0  # phases: vehicles this close to their stop line are demand
    phase_max_wait_s: float = 60.0     # phases: a vehicle waiting this long is served next
    # phases: ... at once (True, until session 29), or when the active phase ends (False)
    phase_starving_preempts: bool = False
    # phases: the maximum green counts from when every movement a phase newly serves has a vehicle
    # past its stop line (True), at most phase_max_clearance_s after the switch, or from the
    # switch (False, the default)
    phase_green_from_crossing: bool = False
    phase_max_clearance_s: float = 10.0
    box_rule: bool = True              # without reservations: no waiting inside the junction (fallback.py)
    box_free_speed_mps: float = 3.0    # box rule: ending the horizon inside slower than this is waiting
    protect_uncommitted: bool = True   # every uncommitted vehicle's hardest stop is an obstacle in the walk
    leader_stop_check: bool = True     # a follower's plan leaves it able to stop behind its leader next query
    slow_obstacle_mps: float = 2.0     # protect_uncommitted=false: only those this slow (sessions 3-5)
    promotions_per_vehicle: float = 0.5  # fallback promotions per planned vehicle and query (at least 12)
    # path confirmation
    map_margin_m: float = 5.0
    lane_tolerance_m: float = 1.5
    # low-level planner (helper C's sampler)
    low_level: str = "diffusion"       # "diffusion" (learned prior + guidance) or "guidance_only"
    checkpoint: str = ""               # "" = the shipped planner_node/models/prior.pt
    sampler: str = "ddpm"              # the shipped prior's tuned default (docs/prior.md)
    denoise_steps: int = 5
    warm_start_steps: int = 2
    warm_start: bool = True
    seed: int = 0
    torch_threads: int = 1            # 1 is far more robust than 2 on a shared 2-core box (docs/prior.md)
    # > 0: the node polls (busy) from the states of the step before a planning step until that
    # step's states arrive, at most this long (planner_node.node.Prewarm). On the dev VM a query
    # right after an idle pause took 15-20 % longer in one period (not in a later one), and 0.15 s
    # of polling gained about 5 % in one closed-loop pair, inside the noise (session 21,
    # docs/planner.md): off (0)
    prewarm_s: float = 0.0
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
        if self.coordination not in COORDINATIONS:
            raise ValueError(f"coordination must be one of {', '.join(COORDINATIONS)}, "
                             f"got {self.coordination!r}")
        if self.low_level not in LOW_LEVEL_KINDS:
            raise ValueError(f"low_level must be one of {LOW_LEVEL_KINDS}, got {self.low_level!r}")
        if self.denoise_steps < 1 or self.warm_start_steps < 0 or self.torch_threads < 1:
            raise ValueError("denoise_steps and torch_threads must be >= 1, warm_start_steps >= 0")
        if not (isinstance(self.prewarm_s, int | float) and 0 <= self.prewarm_s <= 1.0):
            raise ValueError(f"prewarm_s must be between 0 and 1 s (0: off), got {self.prewarm_s!r}")
        if not (self.promotions_per_vehicle >= 0 and math.isfinite(self.promotions_per_vehicle)):
            raise ValueError(
                f"promotions_per_vehicle must be finite and >= 0, got {self.promotions_per_vehicle}")
        # the sub-settings validate themselves
        self.splice_settings()
        self.follow_limits()
        self.footprint()
        self.cbs()
        self.fallback_profiles()
        self.confirmation()
        self.reservation_settings()
        self.phase_settings()
        self.window_settings()

    @property
    def horizon_s(self) -> float:
        return (self.horizon_points - 1) * self.time_step_s

    def splice_settings(self) -> SpliceSettings:
        return SpliceSettings(slow_mps=self.hold_splice_slow_mps)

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

    def reservation_settings(self) -> ReservationSettings:
        return ReservationSettings(gap_m=self.clearance_m + self.safety_margin_m,
                                   hold_decel_mps2=self.follow_max_decel_mps2, enter_clear=self.enter_clear)

    def phase_settings(self) -> PhaseSettings:
        return PhaseSettings(min_green_s=self.phase_min_green_s, max_green_s=self.phase_max_green_s,
                             demand_range_m=self.phase_demand_range_m, max_wait_s=self.phase_max_wait_s,
                             starving_preempts=self.phase_starving_preempts,
                             green_from_crossing=self.phase_green_from_crossing,
                             max_clearance_s=self.phase_max_clearance_s)

    def window_settings(self) -> WindowSettings:
        return WindowSettings(margin_s=self.window_margin_s, headway_s=self.window_headway_s,
                              policy=self.window_policy)

    def max_total_promotions(self, n_vehicles: int) -> int:
        return max(12, round(self.promotions_per_vehicle * n_vehicles))

    def confirmation(self) -> ConfirmationSettings:
        return ConfirmationSettings(map_margin_m=self.map_margin_m, lane_tolerance_m=self.lane_tolerance_m,
                                    horizon_s=self.horizon_s)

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
