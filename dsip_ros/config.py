"""Frozen run configuration: what `dsip run` asks for, and what each node process gets.

Pure (no ROS imports). Every value is validated when the dataclass is built; a bad value raises
ValueError naming the field, what it got and what is allowed. Nodes build their config from their
declared ROS parameters with ``from_mapping`` right after declaring them.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

LAYOUTS = {4: 2, 6: 3, 8: 4}            # two-way lanes -> lanes per direction
DENSITIES = ("MinD", "LowD", "MedD", "HigD", "MaxD")
# the demand: Table I's density times demand_scale, with eq. 1's n read as demand_reading
# (sim_bridge.scenario's DEMAND_SCALE_RANGE and DEMAND_SCALINGS, tested equal)
DEMAND_SCALE_RANGE = (0.05, 2.0)
DEMAND_READINGS = ("lanes-per-direction", "lanes-per-movement")
# the signal controllers (Table II's phases): SUMO's own programs, then those decided each step
# (sim_bridge.scenario's SIGNAL_CONTROLLERS and CONTROLLERS, tested equal)
SIGNAL_CONTROLLERS = ("fixed-time", "actuated", "max-pressure", "mplight", "colight")
LEARNED_CONTROLLERS = ("mplight", "colight")   # need a trained checkpoint
CONTROLLERS = (*SIGNAL_CONTROLLERS, "sumo-unregulated", "dsip")
PLANNER_CONTROLLERS = ("dsip",)          # controllers driven by the roadside planner
# named variants of the planner: `--controller NAME` runs dsip with these planner parameters first
PLANNER_VARIANTS: dict[str, tuple[str, ...]] = {
    "dsip-batch": ("window_policy:=batch",),        # windows with platoon precedence
}
SYNC_MODES = ("lockstep", "realtime")
# what dsip run gives the planner itself
RUN_OWNED_PLANNER_PARAMS = ("out_dir", "use_sim_time", "signing_key_file")
# realtime: the planner plans from where the vehicles will be this many steps on, one planning
# period, so that a plan reaching the executors within it takes over without a jump
# (planner_node/intake/lead.py); lockstep needs none (the simulation waits for the plan)
REALTIME_LEAD_STEPS = 4
STEP_LENGTH_S = 0.1
# realtime: a plan must reach the executors before it starts, lead_steps steps after the states it
# comes from, i.e. lead_steps * STEP_LENGTH_S / rtf wall seconds; the states' age when the
# planner reads them (up to a step), their transport and the plan's take the rest of that. So
# dsip run ends the query's CBS search (query_deadline_s) this long before the plan's start, and
# never later than the planner's own deadline (8-lane MaxD, RTF 1: with the planner's
# 0.35 s 41-65 % of the trajectories were taken after their start, with 0.25 s 0-14 %). Sized
# for sending a plan with rosidl objects (90-300 ms); with dsip_ros.wire.encode_plan it takes under
# 20 ms, so the margin is wider than the transport needs: kept, as more CBS time has not been
# shown to help at 8 lanes
REALTIME_PLAN_MARGIN_S = 0.15
PLANNER_QUERY_DEADLINE_S = 0.35          # PlannerConfig.query_deadline_s's default (tested equal)
MIN_QUERY_DEADLINE_S = 0.05


# the planner's largest lead (a quarter of its 64-point horizon, planner_node.config)
MAX_LEAD_STEPS = 16


def fault_lead_steps(faults) -> int:
    """The lead (steps) that covers the longest delay of the link faults on the plan: a plan that
    is held ``delay + jitter`` ms still reaches the executors by its start; at most
    ``MAX_LEAD_STEPS`` (a longer delay leaves late plans, which the executors refuse when they
    would make a vehicle jump)."""
    from dsip_ros.faults import LinkFault

    worst_ms = max((f.delay_ms + f.jitter_ms for f in faults if isinstance(f, LinkFault)), default=0.0)
    if worst_ms <= 0:
        return 0
    return min(math.ceil(worst_ms / (1000.0 * STEP_LENGTH_S) - 1e-9), MAX_LEAD_STEPS)


def realtime_query_deadline_s(lead_steps: int, realtime_factor: float) -> float:
    """The ``query_deadline_s`` dsip run gives the planner in realtime (``REALTIME_PLAN_MARGIN_S``):
    at RTF 1 and a lead of 4 steps 0.25 s; at RTF 0.5 the planner's own 0.35 s; never below
    ``MIN_QUERY_DEADLINE_S`` (the deadline only shortens CBS: the walk always runs)."""
    wall_lead_s = lead_steps * STEP_LENGTH_S / realtime_factor
    left_s = wall_lead_s - REALTIME_PLAN_MARGIN_S
    return round(min(PLANNER_QUERY_DEADLINE_S, max(MIN_QUERY_DEADLINE_S, left_s)), 3)


def _choice(name: str, value: Any, allowed: tuple | dict) -> None:
    if value not in allowed:
        raise ValueError(f"{name} must be one of {', '.join(map(str, allowed))}; got {value!r}")


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def check_demand_scale(value: Any, name: str = "demand_scale") -> float:
    """``value`` as a float when it is a finite number within ``DEMAND_SCALE_RANGE``, else
    ValueError naming it and the range."""
    lo, hi = DEMAND_SCALE_RANGE
    if not (isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
            and lo <= value <= hi):
        raise ValueError(f"{name} must be a finite number within {lo:g}..{hi:g} (a multiplier on "
                         f"Table I's density), got {value!r}")
    return float(value)


def demand_scale_text(demand_scale: float) -> str:
    """The shortest text of a scale that still tells it from every other: "0.25", "2"."""
    short = f"{demand_scale:g}"
    return short if float(short) == demand_scale else repr(float(demand_scale))


def demand_suffix(demand_scale: float, demand_reading: str, sep: str = "-") -> str:
    """What a run's name adds for a demand other than Table I's as it stands: "" at scale 1 read
    lanes-per-direction, else "-x<scale>" and/or "-per-movement" (``sep`` before each)."""
    text = f"{sep}x{demand_scale_text(demand_scale)}" if demand_scale != 1.0 else ""
    if demand_reading != DEMAND_READINGS[0]:
        text += f"{sep}per-movement"
    return text


def _int_range(name: str, value: int, lo: int, hi: int) -> None:
    if not (isinstance(value, int) and not isinstance(value, bool) and lo <= value <= hi):
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")


@dataclass(frozen=True)
class ScenarioChoice:
    """The scenario of a run: layout preset, demand, controller, seed and horizon."""

    layout: int = 4
    density: str = "MedD"
    controller: str = "fixed-time"
    seed: int = 0
    duration_s: float = 300.0
    demand_scale: float = 1.0                       # multiplier on Table I's density
    demand_reading: str = "lanes-per-direction"     # eq. 1's n (ScenarioSpec.demand_scaling)

    def __post_init__(self) -> None:
        _choice("layout", self.layout, LAYOUTS)
        _choice("density", self.density, DENSITIES)
        object.__setattr__(self, "demand_scale", check_demand_scale(self.demand_scale))
        _choice("demand_reading", self.demand_reading, DEMAND_READINGS)
        _choice("controller", self.controller, CONTROLLERS)
        _int_range("seed", self.seed, 0, 2**31 - 1)
        _positive("duration_s", self.duration_s)
        if self.duration_s < STEP_LENGTH_S:
            raise ValueError(
                f"duration_s must cover at least one {STEP_LENGTH_S} s step, got {self.duration_s}"
            )

    @property
    def lanes_per_direction(self) -> int:
        return LAYOUTS[self.layout]

    @property
    def planner_driven(self) -> bool:
        return self.controller in PLANNER_CONTROLLERS

    @property
    def num_steps(self) -> int:
        return round(self.duration_s / STEP_LENGTH_S)

    def label(self) -> str:
        return (f"layout{self.layout}-{self.density}-{self.controller}-seed{self.seed}"
                f"{demand_suffix(self.demand_scale, self.demand_reading)}")


@dataclass(frozen=True)
class BridgeConfig:
    """Settings of the bridge node (``dsip-bridge``)."""

    scenario: ScenarioChoice
    out_dir: Path
    sync: str = "lockstep"
    executor_hosts: int = 1
    lockstep_timeout_s: float = 2.0
    realtime_factor: float = 1.0
    expected_subscribers: int = 1      # matched subscriptions of the states topic before step 0
    startup_timeout_s: float = 60.0
    settle_s: float = 1.0              # extra wait after discovery matched (endpoint matching lags)
    progress_interval_s: float = 5.0   # simulated seconds between PROGRESS lines on stdout

    def __post_init__(self) -> None:
        _choice("sync", self.sync, SYNC_MODES)
        _int_range("executor_hosts", self.executor_hosts, 0, 32)
        _positive("lockstep_timeout_s", self.lockstep_timeout_s)
        _positive("realtime_factor", self.realtime_factor)
        _int_range("expected_subscribers", self.expected_subscribers, 0, 64)
        _positive("startup_timeout_s", self.startup_timeout_s)
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ValueError(f"settle_s must be >= 0, got {self.settle_s}")
        _positive("progress_interval_s", self.progress_interval_s)
        if not str(self.out_dir):
            raise ValueError("out_dir must name a directory")

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any]) -> BridgeConfig:
        """Build from flat parameter values (scenario fields and bridge fields side by side)."""
        scenario_fields = {f.name for f in dataclasses.fields(ScenarioChoice)}
        scenario = ScenarioChoice(**{k: v for k, v in values.items() if k in scenario_fields})
        rest = {k: v for k, v in values.items() if k not in scenario_fields}
        if "out_dir" in rest:
            rest["out_dir"] = Path(rest["out_dir"])
        fields = [f.name for f in dataclasses.fields(cls) if f.name != "scenario"]
        unknown = set(rest) - set(fields)
        if unknown:
            hints = with_close_matches(unknown, [*fields, *scenario_fields])
            raise ValueError(f"unknown bridge settings: {hints}")
        return cls(scenario=scenario, **rest)


@dataclass(frozen=True)
class HostConfig:
    """Settings of one executor host (``dsip-executor-host``)."""

    host_index: int = 0
    num_hosts: int = 1
    controller: str = "fixed-time"
    sync: str = "lockstep"
    vehicle_nodes: bool = True         # one rclpy node per active vehicle (False: measure without)
    plan_wait_s: float = 5.0           # lockstep: how long a planning step waits for its plan
    # readers of the commands topic to match before the host answers any step: the bridge, and the
    # recorder when recording (so no command is lost to discovery)
    command_subscribers: int = 1
    # plans are verified with this public key (dsip_ros.signing); a planner-driven host without one
    # refuses to start unless allow_unsigned says to execute unsigned plans (tests, benchmarks)
    verify_key_file: str = ""
    allow_unsigned: bool = False
    max_plan_age_s: float = 1.0        # simulation seconds: an older plan is rejected as stale
    # link faults on this host's plan subscription (dsip_ros.faults SPEC strings, seeds included)
    faults: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        _int_range("num_hosts", self.num_hosts, 1, 32)
        _int_range("command_subscribers", self.command_subscribers, 1, 16)
        _int_range("host_index", self.host_index, 0, self.num_hosts - 1)
        _choice("controller", self.controller, CONTROLLERS)
        _choice("sync", self.sync, SYNC_MODES)
        _positive("plan_wait_s", self.plan_wait_s)
        _positive("max_plan_age_s", self.max_plan_age_s)
        if self.verify_key_file and self.allow_unsigned:
            raise ValueError("verify_key_file and allow_unsigned exclude each other: either plans are "
                             "verified or unsigned ones are executed")
        if self.planner_driven and not (self.verify_key_file or self.allow_unsigned):
            raise ValueError("a planner-driven executor host needs the planner's verify key "
                             "(--verify-key FILE, made by `dsip keys`) or --allow-unsigned")

    @property
    def planner_driven(self) -> bool:
        return self.controller in PLANNER_CONTROLLERS


@dataclass(frozen=True)
class RunConfig:
    """One `dsip run`: the scenario plus how the deployment is started."""

    scenario: ScenarioChoice
    out_dir: Path
    sync: str = "lockstep"
    record: bool = False
    executor_hosts: int = 1
    lockstep_timeout_s: float = 2.0
    realtime_factor: float = 1.0
    startup_timeout_s: float = 60.0
    vehicle_nodes: bool = True
    progress: bool = True
    # dsip-planner ROS parameters, (name, value) in order; dsip run sets out_dir and use_sim_time
    planner_params: tuple[tuple[str, Any], ...] = ()
    # the live view's WebSocket port (0: any free one); None: no live view
    live_port: int | None = None
    # signed plans (dsip_ros.signing): on unless turned off; keys_dir None: a key pair is made for
    # the run in out_dir/keys
    sign_plans: bool = True
    keys_dir: Path | None = None
    # --fault SPECs (dsip_ros.faults), parsed and given their seeds
    faults: tuple[Any, ...] = ()

    def __post_init__(self) -> None:
        _choice("sync", self.sync, SYNC_MODES)
        if self.live_port is not None:
            _int_range("live_port", self.live_port, 0, 65535)
        if self.keys_dir is not None and not self.sign_plans:
            raise ValueError("keys_dir is given but signing is off")
        from dsip_ros.faults import KillFault, LinkFault

        for fault in self.faults:
            if not isinstance(fault, LinkFault | KillFault):
                raise ValueError(f"faults must be parsed LinkFault/KillFault values, got {fault!r}")
            planner_kill = isinstance(fault, KillFault) and fault.target == "planner"
            if planner_kill and not self.scenario.planner_driven:
                raise ValueError(f"{fault.spec()} needs a planner-driven controller")
            host_kill = isinstance(fault, KillFault) and fault.target == "executor"
            if host_kill and fault.host_index >= self.executor_hosts:
                raise ValueError(f"{fault.spec()} names executor host {fault.host_index}, but the run "
                                 f"has {self.executor_hosts}")
            if isinstance(fault, LinkFault) and not self.scenario.planner_driven:
                raise ValueError(f"{fault.spec()} needs plans: a planner-driven controller")
        _int_range("executor_hosts", self.executor_hosts, 1, 32)
        _positive("lockstep_timeout_s", self.lockstep_timeout_s)
        _positive("realtime_factor", self.realtime_factor)
        _positive("startup_timeout_s", self.startup_timeout_s)
        if self.planner_params and not self.scenario.planner_driven:
            raise ValueError(f"planner parameters need a planner-driven controller "
                             f"({', '.join(PLANNER_CONTROLLERS)}), not {self.scenario.controller}")
        names = [name for name, _ in self.planner_params]
        if len(set(names)) != len(names):
            raise ValueError(f"planner parameters name a setting twice: {names}")
        # every node gets these as ROS parameters, which cannot carry a single quote (ros_param_args)
        texts = [("out_dir", str(self.out_dir)),
                 *((n, v) for n, v in self.planner_params if isinstance(v, str))]
        for name, text in texts:
            if "'" in text:
                raise ValueError(f"{name} cannot contain a single quote (it cannot be passed as a ROS "
                                 f"parameter), got {text!r}")
        for name, value in self.planner_params:
            if name in RUN_OWNED_PLANNER_PARAMS:
                raise ValueError(f"planner parameter {name} is set by dsip run itself (out_dir is the "
                                 "run's directory, use_sim_time is true, signing_key_file comes from "
                                 "--keys); leave it out")
            if not isinstance(value, bool | int | float | str):
                raise ValueError(f"planner parameter {name} must be a bool, int, float or string, "
                                 f"got {value!r}")

    def planner_param_values(self) -> dict[str, Any]:
        """The planner parameters of this run: ``planner_params``; ``lead_steps`` covering the
        delay of the plan link faults (``fault_lead_steps``), in realtime at least
        ``REALTIME_LEAD_STEPS``; with a lead in realtime, ``query_deadline_s`` =
        ``realtime_query_deadline_s``; each unless they set it."""
        values = dict(self.planner_params)
        fault_lead = fault_lead_steps(self.faults) if self.scenario.planner_driven else 0
        if fault_lead and self.sync != "realtime":
            values.setdefault("lead_steps", fault_lead)
        if self.sync == "realtime" and self.scenario.planner_driven:
            values.setdefault("lead_steps", max(REALTIME_LEAD_STEPS, fault_lead))
            lead = values["lead_steps"]
            # with no lead (lead_steps:=0, plans taken on arrival) no deadline could be in time
            if isinstance(lead, int) and not isinstance(lead, bool) and lead > 0:
                values.setdefault("query_deadline_s", realtime_query_deadline_s(lead, self.realtime_factor))
        return values

    @property
    def expected_subscribers(self) -> int:
        """States subscribers the bridge waits for: hosts + planner + recorder + live view."""
        return (self.executor_hosts + int(self.scenario.planner_driven) + int(self.record)
                + int(self.live_port is not None))

    def bridge_config(self) -> BridgeConfig:
        return BridgeConfig(
            scenario=self.scenario, out_dir=self.out_dir, sync=self.sync,
            executor_hosts=self.executor_hosts, lockstep_timeout_s=self.lockstep_timeout_s,
            realtime_factor=self.realtime_factor, expected_subscribers=self.expected_subscribers,
            startup_timeout_s=self.startup_timeout_s,
            # a kill fault is timed by the bridge's progress lines: one every simulated second
            **({"progress_interval_s": 1.0} if self.kill_faults else {}),
        )

    @property
    def keys_path(self) -> Path | None:
        """The folder of the plan-signing key pair (None: signing is off)."""
        if not self.sign_plans:
            return None
        return self.keys_dir if self.keys_dir is not None else self.out_dir / "keys"

    @property
    def link_faults(self) -> tuple[Any, ...]:
        from dsip_ros.faults import LinkFault

        return tuple(f for f in self.faults if isinstance(f, LinkFault))

    @property
    def kill_faults(self) -> tuple[Any, ...]:
        from dsip_ros.faults import KillFault

        return tuple(f for f in self.faults if isinstance(f, KillFault))

    def host_config(self, host_index: int) -> HostConfig:
        return HostConfig(
            host_index=host_index, num_hosts=self.executor_hosts, controller=self.scenario.controller,
            sync=self.sync, vehicle_nodes=self.vehicle_nodes,
            # a host gives up waiting for a plan before the bridge gives up waiting for the host, so
            # a late plan costs a counted plan miss, not a released host as well
            plan_wait_s=max(0.8 * self.lockstep_timeout_s, 0.05),
            **self._host_signing(),
            faults=tuple(f.spec() for f in self.link_faults if f.node == "executor"),
        )

    def _host_signing(self) -> dict[str, Any]:
        if not self.scenario.planner_driven:
            return {}
        keys = self.keys_path
        if keys is None:
            return {"allow_unsigned": True}
        from dsip_ros.signing import PUBLIC_KEY_FILE

        return {"verify_key_file": str(keys / PUBLIC_KEY_FILE)}

    def to_json_dict(self) -> dict[str, Any]:
        return {
            **dataclasses.asdict(self.scenario), "out_dir": str(self.out_dir), "sync": self.sync,
            "record": self.record, "executor_hosts": self.executor_hosts,
            "lockstep_timeout_s": self.lockstep_timeout_s, "realtime_factor": self.realtime_factor,
            "vehicle_nodes": self.vehicle_nodes, "planner_params": self.planner_param_values(),
            "sign_plans": self.sign_plans,
            "keys_dir": str(self.keys_path) if self.keys_path is not None else None,
            "faults": [f.spec() for f in self.faults],
        }


# parameters every rclpy (Jazzy) node declares itself: not settings of ours
STANDARD_ROS_PARAMS = ("use_sim_time", "start_type_description_service")


def without_standard_params(values: Mapping[str, Any]) -> dict[str, Any]:
    """``values`` less the parameters every node has (``STANDARD_ROS_PARAMS``, ``qos_overrides.*``):
    what is left of a node's declared overrides must be its own settings."""
    return {k: v for k, v in values.items()
            if k not in STANDARD_ROS_PARAMS and not k.startswith("qos_overrides.")}


def with_close_matches(names, known) -> str:
    """``names`` (sorted, comma-separated), each with the closest of ``known`` when there are any:
    "use_cb (did you mean use_cbs?)"."""
    hints = []
    for name in sorted(names):
        close = difflib.get_close_matches(name, list(known), n=3)
        hints.append(name + (f" (did you mean {', '.join(close)}?)" if close else ""))
    return ", ".join(hints)


_BOOL_TEXT = {"true": True, "True": True, "TRUE": True, "false": False, "False": False, "FALSE": False}


def parse_param_assignment(text: str) -> tuple[str, Any]:
    """``NAME:=VALUE`` (the ``--ros-args -p`` form) to (name, value), the value typed as ROS reads a
    scalar: true/false (also True, TRUE, ...) a bool, an integer literal an int, a decimal or
    exponent literal a float, anything else a string (one pair of surrounding quotes removed, so
    ``'1'`` stays the string "1"). Raises ValueError saying what the form is."""
    name, sep, raw = text.partition(":=")
    name = name.strip()
    if not sep or not name or any(c.isspace() for c in name):
        raise ValueError(f"a parameter is NAME:=VALUE (e.g. use_cbs:=false), got {text!r}")
    raw = raw.strip()
    if len(raw) >= 2 and raw[0] == raw[-1] and raw[0] in "'\"":
        return name, raw[1:-1]
    if raw in _BOOL_TEXT:
        return name, _BOOL_TEXT[raw]
    try:
        return name, int(raw)
    except ValueError:
        pass
    try:
        value = float(raw)
    except ValueError:
        return name, raw
    # float() also reads "nan" and "infinity": only literals with a digit are numbers here
    return (name, value) if any(c.isdigit() for c in raw) else (name, raw)


def ros_param_args(values: Mapping[str, Any]) -> list[str]:
    """``--ros-args -p k:=v ...`` for a child process (booleans as true/false, paths as strings).

    A string is quoted where ROS would otherwise read it as something else (empty, spaces, a
    colon, or a number or boolean literal such as "1"); one with a single quote cannot be passed
    and raises ValueError (it used to lose the quote)."""
    args = ["--ros-args"]
    for key, value in values.items():
        if isinstance(value, bool):
            text = "true" if value else "false"
        elif isinstance(value, float):
            text = repr(value)
        elif isinstance(value, int):
            text = str(value)
        else:
            text = str(value)
            if "'" in text:
                raise ValueError(f"parameter {key}: a value with a single quote cannot be passed on a "
                                 f"ROS command line, got {text!r}")
            if (not text or any(c in text for c in ':" ')
                    or parse_param_assignment(f"{key}:={text}")[1] != text):
                text = f"'{text}'"
        args += ["-p", f"{key}:={text}"]
    return args


def bridge_param_values(config: BridgeConfig) -> dict[str, Any]:
    """The flat parameter values of a bridge config (inverse of ``BridgeConfig.from_mapping``)."""
    values: dict[str, Any] = dataclasses.asdict(config.scenario)
    values["duration_s"] = float(values["duration_s"])
    values["demand_scale"] = float(values["demand_scale"])
    for f in dataclasses.fields(BridgeConfig):
        if f.name == "scenario":
            continue
        v = getattr(config, f.name)
        values[f.name] = str(v) if isinstance(v, Path) else (float(v) if f.type == "float" else v)
    return values


def host_param_values(config: HostConfig) -> dict[str, Any]:
    values = dataclasses.asdict(config)
    values["plan_wait_s"] = float(values["plan_wait_s"])
    return values
