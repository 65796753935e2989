"""What a campaign runs: a grid of rows read from a TOML file (or built from flags), checked whole
before any row starts.

A campaign file (``campaigns/*.toml``) has these keys, all optional (the defaults are those of
``dsip experiments`` without flags)::

    layouts = [4, 6, 8]                    # two-way lanes
    densities = ["MinD", "MedD"]           # Table I
    demand_scales = [0.25, 0.5]            # multipliers on the density, 0.05..2
    demand_reading = "lanes-per-direction" # or "lanes-per-movement" (eq. 1's n)
    controllers = ["dsip", "fixed-time", "dsip-slow"]   # CONTROLLER_VARIANTS' names or [variants]'
    seeds = [0, 1, 2]                      # or: seeds = { range = [0, 30] } (0..29)
    duration_s = 1000                      # simulated seconds per row
    out = "runs/paper"                     # relative to the working directory

    [variants.dsip-slow]                   # an extra variant, run where `controllers` names it
    controller = "dsip"
    planner_params = { denoise_steps = 20 }   # or ["denoise_steps:=20"]

An unknown key, layout, density, demand reading, controller or planner parameter raises
CampaignError naming the key (and the closest known names); planner parameters are checked
against ``planner_node.config.PlannerConfig`` as the planner node checks them at start-up.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dsip_ros.config import (
    CONTROLLERS,
    DEMAND_READINGS,
    DENSITIES,
    LAYOUTS,
    LEARNED_CONTROLLERS,
    PLANNER_CONTROLLERS,
    PLANNER_VARIANTS,
    SIGNAL_CONTROLLERS,
    STEP_LENGTH_S,
    check_demand_scale,
    demand_suffix,
    parse_param_assignment,
    with_close_matches,
)


class CampaignError(ValueError):
    """A campaign that cannot run as given; the message names the key."""


@dataclass(frozen=True)
class Variant:
    """A controller as a campaign runs it: its name (the rows' ``controller`` column), the
    controller ``dsip run`` starts and the planner parameters it gives it (``NAME:=VALUE``)."""

    name: str
    controller: str
    planner_params: tuple[str, ...] = ()


DSIP = Variant("dsip", "dsip")
FIXED = Variant("fixed-time", "fixed-time")
DSIP_BATCH = Variant("dsip-batch", "dsip", PLANNER_VARIANTS["dsip-batch"])
NO_CBS = Variant("dsip-no-cbs", "dsip", ("use_cbs:=false",))
# the other signal baselines, each run as its own controller
SIGNAL_VARIANTS = tuple(Variant(name, name) for name in SIGNAL_CONTROLLERS if name != FIXED.name)
CONTROLLER_VARIANTS = (DSIP, DSIP_BATCH, FIXED, *SIGNAL_VARIANTS)
ABLATION_VARIANTS = (NO_CBS,)
BASELINE = FIXED.name            # what every other controller is compared with

DEFAULT_LAYOUTS = tuple(sorted(LAYOUTS))
DEFAULT_CONTROLLERS = ("dsip", "fixed-time")
DEFAULT_SEEDS = (1,)
DEFAULT_DURATION_S = 1000.0
KEYS = ("layouts", "densities", "demand_scales", "demand_reading", "controllers", "variants", "seeds",
        "duration_s", "out")
VARIANT_KEYS = ("controller", "planner_params")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]*")     # a variant name is part of a directory name


@dataclass(frozen=True)
class Row:
    """One ``dsip run`` of a campaign."""

    layout: int
    density: str
    demand_scale: float
    demand_reading: str
    seed: int
    variant: Variant
    duration_s: float

    @property
    def name(self) -> str:
        """Its directory: ``L4-MedD-s0-dsip-1000s``, with ``-x<scale>`` and ``-per-movement`` after
        it for another demand (so scales never share a directory)."""
        return (f"L{self.layout}-{self.density}-s{self.seed}-{self.variant.name}-{self.duration_s:g}s"
                f"{demand_suffix(self.demand_scale, self.demand_reading)}")


@dataclass(frozen=True)
class Campaign:
    """A checked grid: every combination of its lists is one row."""

    layouts: tuple[int, ...] = DEFAULT_LAYOUTS
    densities: tuple[str, ...] = DENSITIES
    demand_scales: tuple[float, ...] = (1.0,)
    demand_reading: str = DEMAND_READINGS[0]
    controllers: tuple[str, ...] = DEFAULT_CONTROLLERS
    variants: Mapping[str, Variant] = field(default_factory=dict)   # the file's own variants
    seeds: tuple[int, ...] = DEFAULT_SEEDS
    duration_s: float = DEFAULT_DURATION_S
    out: Path | None = None
    source: str = "flags"          # the file it came from, for messages

    def __post_init__(self) -> None:
        check(self)

    def variant(self, name: str) -> Variant:
        return {**{v.name: v for v in CONTROLLER_VARIANTS}, **self.variants}[name]

    def selected_variants(self) -> list[Variant]:
        return [self.variant(name) for name in self.controllers]

    def rows(self) -> list[Row]:
        """Layout, then density, demand scale, seed and controller (the order they run in)."""
        return [Row(layout, density, scale, self.demand_reading, seed, variant, self.duration_s)
                for layout in self.layouts for density in self.densities for scale in self.demand_scales
                for seed in self.seeds for variant in self.selected_variants()]

    def replace(self, **changes: Any) -> Campaign:
        """A copy with some keys replaced (the flags of ``dsip experiments``), checked again."""
        return dataclasses.replace(self, **changes)


def _fail(source: str, message: str) -> CampaignError:
    return CampaignError(f"{source}: {message}")


def _list(source: str, key: str, value: Any) -> list:
    if not isinstance(value, list | tuple) or not value:
        raise _fail(source, f"{key} must be a non-empty list, got {value!r}")
    return list(value)


def _choices(source: str, key: str, values: Sequence, allowed: Sequence, what: str, whats: str) -> None:
    for v in values:
        if v not in allowed or isinstance(v, bool):
            hint = with_close_matches([str(v)], [str(a) for a in allowed]) if isinstance(v, str) else repr(v)
            raise _fail(source, f"{key}: unknown {what} {hint}; the {whats} are "
                                f"{', '.join(map(str, allowed))}")
    dupes = sorted({str(v) for v in values if list(values).count(v) > 1})
    if dupes:
        raise _fail(source, f"{key} names {', '.join(dupes)} more than once")


def check(c: Campaign) -> None:
    """Raise CampaignError for the first key of ``c`` that cannot run."""
    src = c.source
    _choices(src, "layouts", _list(src, "layouts", c.layouts), sorted(LAYOUTS), "layout", "layouts")
    _choices(src, "densities", _list(src, "densities", c.densities), DENSITIES, "density", "densities")
    for x in _list(src, "demand_scales", c.demand_scales):
        try:
            check_demand_scale(x, "demand_scales")
        except ValueError as exc:
            raise _fail(src, str(exc)) from exc
    if len(set(c.demand_scales)) != len(c.demand_scales):
        raise _fail(src, f"demand_scales names a scale more than once: {list(c.demand_scales)}")
    _choices(src, "demand_reading", [c.demand_reading], DEMAND_READINGS, "demand reading",
             "demand readings")
    for name, v in c.variants.items():
        check_variant(src, name, v)
    known = [*(v.name for v in CONTROLLER_VARIANTS), *c.variants]
    _choices(src, "controllers", _list(src, "controllers", c.controllers), known, "controller", "controllers")
    check_checkpoints(c)
    seeds = _list(src, "seeds", c.seeds)
    for s in seeds:
        if not (isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= 2**31 - 1):
            raise _fail(src, f"seeds: a seed is an integer in [0, 2^31 - 1], got {s!r}")
    if len(set(seeds)) != len(seeds):
        raise _fail(src, f"seeds names a seed more than once: {seeds}")
    d = c.duration_s
    if not (isinstance(d, int | float) and not isinstance(d, bool) and math.isfinite(d)
            and d >= STEP_LENGTH_S):
        raise _fail(src, f"duration_s must be a number of simulated seconds >= {STEP_LENGTH_S}, got {d!r}")


def check_checkpoints(c: Campaign) -> None:
    """Every learned controller the campaign runs has a checkpoint for every layout it runs at."""
    from sim_bridge.signals.learned.checkpoint import (
        CheckpointError,
        default_checkpoint_path,
        read_checkpoint,
    )

    learned = sorted({v.controller for v in c.selected_variants() if v.controller in LEARNED_CONTROLLERS})
    for name in learned:
        for layout in c.layouts:
            try:
                read_checkpoint(default_checkpoint_path(name, layout), name, layout)
            except CheckpointError as exc:
                raise _fail(c.source, f"controllers: {name}: {exc}") from exc


def check_variant(source: str, name: str, v: Variant) -> None:
    """The variant's name, controller and planner parameters (against PlannerConfig)."""
    key = f"variants.{name}"
    if not _NAME.fullmatch(name):
        raise _fail(source, f"{key}: a variant name is letters, digits and _.+- (it names the rows' "
                            "directories)")
    if name in {b.name for b in CONTROLLER_VARIANTS}:
        raise _fail(source, f"{key}: {name} is a built-in controller variant; give yours another name")
    if v.controller not in CONTROLLERS:
        raise _fail(source, f"{key}.controller: unknown controller "
                            f"{with_close_matches([str(v.controller)], CONTROLLERS)}; the controllers are "
                            f"{', '.join(CONTROLLERS)}")
    if v.planner_params and v.controller not in PLANNER_CONTROLLERS:
        raise _fail(source, f"{key}.planner_params: planner parameters need a planner-driven controller "
                            f"({', '.join(PLANNER_CONTROLLERS)}), not {v.controller}")
    try:
        check_planner_params(v.planner_params)
    except ValueError as exc:
        raise _fail(source, f"{key}.planner_params: {exc}") from exc


def planner_param_pairs(items: Sequence[str]) -> dict[str, Any]:
    """``NAME:=VALUE`` strings to typed values, the last of a name kept (as ``dsip run`` does)."""
    values: dict[str, Any] = {}
    for item in items:
        name, value = parse_param_assignment(item)
        values.pop(name, None)
        values[name] = value
    return values


def check_planner_params(items: Sequence[str]) -> None:
    """ValueError unless the planner takes these parameters (names, types and values)."""
    pairs = planner_param_pairs(items)
    if not pairs:
        return
    from dsip_ros.config import RUN_OWNED_PLANNER_PARAMS
    from planner_node.config import PlannerConfig

    owned = sorted(set(pairs) & set(RUN_OWNED_PLANNER_PARAMS))
    if owned:
        raise ValueError(f"{', '.join(owned)} is set by dsip run itself; leave it out")
    PlannerConfig.from_params(pairs)


def param_text(name: str, value: Any) -> str:
    """A TOML value as a ``NAME:=VALUE`` string that reads back as the same type."""
    if isinstance(value, bool):
        return f"{name}:={'true' if value else 'false'}"
    if isinstance(value, int | float):
        return f"{name}:={value!r}"
    if isinstance(value, str):
        return f'{name}:="{value}"'
    raise ValueError(f"planner parameter {name} must be a bool, number or string, got {value!r}")


def _variant(source: str, name: str, table: Any) -> Variant:
    key = f"variants.{name}"
    if not isinstance(table, dict):
        raise _fail(source, f"{key} must be a table with controller and planner_params")
    unknown = set(table) - set(VARIANT_KEYS)
    if unknown:
        raise _fail(source, f"{key}: unknown key {with_close_matches(unknown, VARIANT_KEYS)}; the keys are "
                            f"{', '.join(VARIANT_KEYS)}")
    if "controller" not in table:
        raise _fail(source, f"{key}.controller is missing (one of {', '.join(CONTROLLERS)})")
    raw = table.get("planner_params", [])
    try:
        if isinstance(raw, dict):
            params = tuple(param_text(k, v) for k, v in raw.items())
        elif isinstance(raw, list) and all(isinstance(p, str) for p in raw):
            params = tuple(raw)
            planner_param_pairs(params)
        else:
            raise ValueError(f"planner_params is a table (name = value) or a list of NAME:=VALUE "
                             f"strings, got {raw!r}")
    except ValueError as exc:
        raise _fail(source, f"{key}.planner_params: {exc}") from exc
    return Variant(name, table["controller"], params)


def _seeds(source: str, value: Any) -> tuple[int, ...]:
    if isinstance(value, dict):
        unknown = set(value) - {"range"}
        if unknown:
            raise _fail(source, f"seeds: unknown key {with_close_matches(unknown, ['range'])}; seeds is a "
                                "list or { range = [FIRST, END] }")
        r = value.get("range")
        if not (isinstance(r, list) and len(r) == 2 and all(isinstance(x, int) and not isinstance(x, bool)
                                                               for x in r) and 0 <= r[0] < r[1]):
            raise _fail(source, f"seeds.range must be [FIRST, END] with 0 <= FIRST < END (END not "
                                f"included), got {r!r}")
        return tuple(range(r[0], r[1]))
    return tuple(_list(source, "seeds", value))


def parse_campaign(data: Mapping[str, Any], source: str = "campaign") -> Campaign:
    """A Campaign from a parsed TOML document; CampaignError naming the first bad key."""
    unknown = set(data) - set(KEYS)
    if unknown:
        raise _fail(source, f"unknown key {with_close_matches(unknown, KEYS)}; the keys are "
                            f"{', '.join(KEYS)}")
    values: dict[str, Any] = {"source": source}
    for key in ("layouts", "densities", "demand_scales", "controllers"):
        if key in data:
            values[key] = tuple(_list(source, key, data[key]))
    if "seeds" in data:
        values["seeds"] = _seeds(source, data["seeds"])
    if "demand_reading" in data:
        values["demand_reading"] = data["demand_reading"]
    if "duration_s" in data:
        values["duration_s"] = data["duration_s"]
    if "out" in data:
        if not isinstance(data["out"], str) or not data["out"]:
            raise _fail(source, f"out must be a directory name, got {data['out']!r}")
        values["out"] = Path(data["out"])
    if "variants" in data:
        if not isinstance(data["variants"], dict):
            raise _fail(source, "variants must be tables: [variants.NAME]")
        values["variants"] = {name: _variant(source, name, t) for name, t in data["variants"].items()}
        unused = sorted(set(values["variants"]) - set(values.get("controllers", DEFAULT_CONTROLLERS)))
        if unused:
            raise _fail(source, f"variants.{unused[0]} is defined but controllers does not name it "
                                "(add it to controllers, or remove its table)")
    return Campaign(**values)


def load_campaign(path: Path) -> Campaign:
    """Read and check a campaign file."""
    try:
        data = tomllib.loads(Path(path).read_text())
    except OSError as exc:
        raise CampaignError(f"cannot read the campaign file {path}: {exc.strerror or exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: not valid TOML: {exc}") from exc
    return parse_campaign(data, str(path))
