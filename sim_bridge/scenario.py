"""The seed's isolated four-leg intersections: network, demand (eq. 1, Table I) and signal plan (Table II).

``generate_scenario(spec)`` writes plain XML (nodes, edges, connections), runs netconvert, writes the
routes and, for the signal controllers SUMO runs itself (fixed-time, actuated), the 4-phase tlLogic;
results are cached by a hash of
every parameter plus ``GENERATOR_VERSION`` and created atomically (temp dir + rename).

Geometry: the junction node ``C`` is at (0, 0) (netconvert offset normalisation disabled); the arms
``N, E, S, W`` end ``approach_length_m`` away. Edge ``<arm>_in`` runs from the arm end to ``C``,
``<arm>_out`` from ``C`` back out. Right-hand traffic, lane 0 rightmost.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sim_bridge.errors import ScenarioError

GENERATOR_VERSION = "4"

ARMS = ("N", "E", "S", "W")          # clockwise; index arithmetic below relies on this order
MOVEMENTS = ("L", "S", "R")
# the signal controllers: SUMO runs fixed-time and actuated from the loaded tlLogic; the others
# are decided each step in Python (sim_bridge.signals) and set through libsumo
PROGRAM_SIGNALS = ("fixed-time", "actuated")
RUNTIME_SIGNALS = ("max-pressure", "mplight", "colight")
SIGNAL_CONTROLLERS = (*PROGRAM_SIGNALS, *RUNTIME_SIGNALS)
CONTROLLERS = (*SIGNAL_CONTROLLERS, "sumo-unregulated", "dsip")
LAYOUT_PRESETS = {4: 2, 6: 3, 8: 4}  # two-way lanes -> lanes per direction
DEMAND_SCALINGS = ("lanes-per-direction", "lanes-per-movement")
DEMAND_SCALE_RANGE = (0.05, 2.0)     # multiplier on Table I's density, so demand can be swept
JUNCTION_ID = "C"
VTYPE_ID = "cav"
FIXED_PROGRAM_ID = "dsip_fixed"
ACTUATED_PROGRAM_ID = "dsip_actuated"


@dataclass(frozen=True)
class DemandLevel:
    """Table I: veh/(h*lane) for left and right turns, and for straight."""

    name: str
    left_right_veh_per_h_lane: float
    straight_veh_per_h_lane: float

    def per_lane_rate(self, movement: str) -> float:
        if movement not in MOVEMENTS:
            raise ValueError(f"movement must be one of {MOVEMENTS}, got {movement!r}")
        return self.straight_veh_per_h_lane if movement == "S" else self.left_right_veh_per_h_lane


DENSITIES: dict[str, DemandLevel] = {
    d.name: d
    for d in (
        DemandLevel("MinD", 240.0, 480.0),
        DemandLevel("LowD", 300.0, 600.0),
        DemandLevel("MedD", 384.0, 768.0),
        DemandLevel("HigD", 480.0, 960.0),
        DemandLevel("MaxD", 600.0, 1200.0),
    )
}


@dataclass(frozen=True)
class SignalPlan:
    """Table II (left 20 s, straight 40 s, right always green) plus the clearance this project adds,
    and the timing of SUMO's gap-based actuated control over the same four phases.

    Actuated values: ``max_gap_s`` 3 s, ``detector_gap_s`` 2 s and ``passing_time_s`` 2 s are the
    defaults of SUMO's actuated tlLogic (SUMO docs, Simulation/Traffic_Lights, "Actuated Traffic
    Lights"); ``actuated_max_green_s`` 50 s is netconvert's default maximum for generated actuated
    programs (``--tls.max-dur``). ``actuated_min_green_s`` is 6 s, not netconvert's 5 s
    (``--tls.min-dur``): SUMO places the detectors 22.5 m before the stop line here and requires a
    minimum green that clears the vehicles between them and the stop line, floor(22.5 / 7.5 m) x
    passing time 2 s = 6 s (it warns at 5 s). A green past its minimum ends once its lanes'
    detectors saw no vehicle for ``max_gap_s``, or at its maximum."""

    left_green_s: float = 20.0
    straight_green_s: float = 40.0
    amber_s: float = 3.0
    all_red_s: float = 2.0
    actuated_min_green_s: float = 6.0
    actuated_max_green_s: float = 50.0
    max_gap_s: float = 3.0
    detector_gap_s: float = 2.0
    passing_time_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("left_green_s", "straight_green_s", "actuated_min_green_s", "max_gap_s",
                     "detector_gap_s", "passing_time_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"signal plan {name} must be > 0, got {value}")
        for name in ("amber_s", "all_red_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"signal plan {name} must be >= 0, got {value}")
        if not (math.isfinite(self.actuated_max_green_s)
                and self.actuated_max_green_s >= self.actuated_min_green_s):
            raise ValueError(f"signal plan actuated_max_green_s must be >= actuated_min_green_s "
                             f"({self.actuated_min_green_s}), got {self.actuated_max_green_s}")

    @property
    def cycle_s(self) -> float:
        return 2 * (self.left_green_s + self.straight_green_s) + 4 * (self.amber_s + self.all_red_s)


@dataclass(frozen=True)
class ScenarioSpec:
    lanes_per_direction: int = 2
    approach_length_m: float = 200.0
    density: str = "MedD"
    seed: int = 0
    duration_s: float = 1000.0
    step_length_s: float = 0.1
    controller: str = "fixed-time"
    speed_limit_mps: float = 13.89
    lane_width_m: float = 3.5
    min_headway_s: float = 0.1
    signal_plan: SignalPlan = field(default_factory=SignalPlan)
    # eq. 1's n: "lanes-per-direction" (default) gives every movement n * d, so L:S:R = 1:2:1 exactly;
    # "lanes-per-movement" gives each movement (its own approach lanes) * d, so every lane carries
    # its Table I per-lane rate (L:S:R is then 1:2:1 only with one straight lane)
    demand_scaling: str = "lanes-per-direction"
    # multiplies every movement's rate: Table I's level times this (1 = the table itself)
    demand_scale: float = 1.0

    def __post_init__(self) -> None:
        if not (isinstance(self.lanes_per_direction, int) and 1 <= self.lanes_per_direction <= 5):
            raise ValueError(f"lanes_per_direction must be an integer 1..5, got {self.lanes_per_direction!r}")
        if not (math.isfinite(self.approach_length_m) and 30.0 <= self.approach_length_m <= 5000.0):
            raise ValueError(f"approach_length_m must be within 30..5000 m, got {self.approach_length_m}")
        if self.density not in DENSITIES:
            raise ValueError(f"density must be one of {', '.join(DENSITIES)}, got {self.density!r}")
        if not (isinstance(self.seed, int) and self.seed >= 0):
            raise ValueError(f"seed must be a non-negative integer, got {self.seed!r}")
        if not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be > 0, got {self.duration_s}")
        if not (math.isfinite(self.step_length_s) and 0.001 <= self.step_length_s <= 1.0):
            raise ValueError(f"step_length_s must be within 0.001..1 s, got {self.step_length_s}")
        if self.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {', '.join(CONTROLLERS)}, got {self.controller!r}")
        if not (math.isfinite(self.speed_limit_mps) and self.speed_limit_mps > 0):
            raise ValueError(f"speed_limit_mps must be > 0, got {self.speed_limit_mps}")
        if not (math.isfinite(self.lane_width_m) and 2.5 <= self.lane_width_m <= 5.0):
            raise ValueError(f"lane_width_m must be within 2.5..5 m, got {self.lane_width_m}")
        if not (math.isfinite(self.min_headway_s) and self.min_headway_s > 0):
            raise ValueError(f"min_headway_s must be > 0, got {self.min_headway_s}")
        if self.demand_scaling not in DEMAND_SCALINGS:
            raise ValueError(
                f"demand_scaling must be one of {', '.join(DEMAND_SCALINGS)}, got {self.demand_scaling!r}"
            )
        lo, hi = DEMAND_SCALE_RANGE
        scale = self.demand_scale
        if not (isinstance(scale, int | float) and not isinstance(scale, bool) and math.isfinite(scale)
                and lo <= scale <= hi):
            raise ValueError(f"demand_scale must be a finite number within {lo:g}..{hi:g}, got {scale!r}")
        object.__setattr__(self, "demand_scale", float(scale))   # 1 and 1.0: one cache key

    @classmethod
    def from_layout(cls, layout: int, **kwargs) -> ScenarioSpec:
        """The seed's presets: ``layout`` = two-way lanes 4, 6 or 8 (2, 3, 4 lanes per direction)."""
        if layout not in LAYOUT_PRESETS:
            raise ValueError(
                f"layout must be one of {sorted(LAYOUT_PRESETS)} (two-way lanes), got {layout!r}"
            )
        return cls(lanes_per_direction=LAYOUT_PRESETS[layout], **kwargs)

    @property
    def layout(self) -> int:
        """Two-way lane count (4, 6, 8 for the seed's presets)."""
        return 2 * self.lanes_per_direction

    @property
    def signalised(self) -> bool:
        """A signalised junction (every signal controller); the others are unregulated."""
        return self.controller in SIGNAL_CONTROLLERS

    @property
    def signal_program(self) -> bool:
        """SUMO runs the junction's tlLogic itself (fixed-time, actuated), loaded as tls.add.xml."""
        return self.controller in PROGRAM_SIGNALS

    @property
    def demand(self) -> DemandLevel:
        return DENSITIES[self.density]

    def movement_rate_veh_per_h(self, movement: str) -> float:
        """Demand of one movement of one approach, n * d of eq. 1 (see ``demand_scaling`` for n),
        times ``demand_scale``."""
        if self.demand_scaling == "lanes-per-direction":
            n = self.lanes_per_direction
        else:
            n = len(movement_lanes(self.lanes_per_direction, movement))
        return n * self.demand.per_lane_rate(movement) * self.demand_scale

    def cache_key(self) -> str:
        payload = {"generator": GENERATOR_VERSION, "spec": asdict(self)}
        blob = json.dumps(payload, sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:20]


@dataclass(frozen=True)
class PlannedDeparture:
    vehicle_id: str
    depart_s: float
    approach: str
    movement: str
    depart_lane: int
    route_edges: tuple[str, str]


@dataclass(frozen=True)
class ScenarioFiles:
    net_file: Path
    route_file: Path
    additional_files: tuple[Path, ...]
    spec: ScenarioSpec
    directory: Path | None = None

    def planned_departures(self) -> dict[str, float]:
        """vehicle id -> planned depart time from the route file."""
        return {d.vehicle_id: d.depart_s for d in load_departures(self.route_file)}


# --- movements and lanes ----------------------------------------------------------------------

def movement_target(approach: str, movement: str) -> str:
    """Arm a vehicle from ``approach`` leaves by (right-hand traffic, arms clockwise N, E, S, W)."""
    i = ARMS.index(approach)
    offset = {"R": 3, "S": 2, "L": 1}[movement]
    return ARMS[(i + offset) % 4]


def movement_lanes(lanes_per_direction: int, movement: str) -> list[tuple[int, int]]:
    """(approach lane, exit lane) pairs of a movement; lane 0 rightmost.

    n >= 3: right 0->0, straight k->k for k in 1..n-2, left n-1->n-1.
    n == 2: right 0->0 and straight 0->1 share lane 0, left 1->1 (straight and left share exit
    lane 1 but are never green together; right turns, always green, own exit lane 0).
    n == 1: the one lane serves every movement.
    """
    n = lanes_per_direction
    if n == 1:
        return [(0, 0)]
    if n == 2:
        return {"R": [(0, 0)], "S": [(0, 1)], "L": [(1, 1)]}[movement]
    if movement == "R":
        return [(0, 0)]
    if movement == "L":
        return [(n - 1, n - 1)]
    return [(k, k) for k in range(1, n - 1)]


# --- plain XML --------------------------------------------------------------------------------

def _write_xml(root: ET.Element, path: Path) -> None:
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)


def _arm_xy(arm: str, dist_m: float) -> tuple[float, float]:
    return {"N": (0.0, dist_m), "E": (dist_m, 0.0), "S": (0.0, -dist_m), "W": (-dist_m, 0.0)}[arm]


def write_plain_network(spec: ScenarioSpec, out_dir: Path) -> tuple[Path, Path, Path]:
    nodes = ET.Element("nodes")
    junction_type = "traffic_light" if spec.signalised else "unregulated"
    attrs = {"id": JUNCTION_ID, "x": "0.00", "y": "0.00", "type": junction_type}
    if spec.signalised:
        attrs["tlType"] = "static"
    ET.SubElement(nodes, "node", attrs)
    for arm in ARMS:
        x, y = _arm_xy(arm, spec.approach_length_m)
        ET.SubElement(nodes, "node", {"id": arm, "x": f"{x:.2f}", "y": f"{y:.2f}", "type": "dead_end"})

    edges = ET.Element("edges")
    for arm in ARMS:
        common = {"numLanes": str(spec.lanes_per_direction), "speed": f"{spec.speed_limit_mps:.2f}",
                  "width": f"{spec.lane_width_m:.2f}", "priority": "1"}
        ET.SubElement(edges, "edge", {"id": f"{arm}_in", "from": arm, "to": JUNCTION_ID, **common})
        ET.SubElement(edges, "edge", {"id": f"{arm}_out", "from": JUNCTION_ID, "to": arm, **common})

    cons = ET.Element("connections")
    for arm in ARMS:
        for movement in MOVEMENTS:
            target = movement_target(arm, movement)
            for from_lane, to_lane in movement_lanes(spec.lanes_per_direction, movement):
                c = {"from": f"{arm}_in", "to": f"{target}_out", "fromLane": str(from_lane),
                     "toLane": str(to_lane)}
                if movement == "R" and spec.signalised:
                    c["uncontrolled"] = "true"
                ET.SubElement(cons, "connection", c)

    paths = (out_dir / "plain.nod.xml", out_dir / "plain.edg.xml", out_dir / "plain.con.xml")
    for root, path in zip((nodes, edges, cons), paths, strict=True):
        _write_xml(root, path)
    return paths


def netconvert_binary() -> Path:
    """The venv's netconvert, else eclipse-sumo's ``SUMO_HOME/bin``, else the one on PATH."""
    candidates = [Path(sys.prefix) / "bin" / "netconvert"]
    try:
        import sumo

        candidates.append(Path(sumo.SUMO_HOME) / "bin" / "netconvert")
    except (ImportError, AttributeError):
        pass
    for candidate in candidates:
        if candidate.exists():
            return candidate
    found = shutil.which("netconvert")
    if found:
        return Path(found)
    raise ScenarioError(
        f"netconvert not found (looked for {', '.join(map(str, candidates))} and on PATH): install "
        "eclipse-sumo into this environment (pip install eclipse-sumo)"
    )


def build_network(spec: ScenarioSpec, out_dir: Path) -> Path:
    nod, edg, con = write_plain_network(spec, out_dir)
    net = out_dir / "net.net.xml"
    cmd = [
        str(netconvert_binary()), "--node-files", str(nod), "--edge-files", str(edg),
        "--connection-files", str(con), "--output-file", str(net),
        "--no-turnarounds", "true", "--offset.disable-normalization", "true",
        "--tls.default-type", "static", "--no-warnings", "true", "--seed", "0",
    ]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise ScenarioError(f"netconvert could not run ({' '.join(cmd)}): {exc}") from exc
    if proc.returncode != 0 or not net.exists():
        raise ScenarioError(
            f"netconvert failed with exit code {proc.returncode}: {proc.stderr.strip()[-2000:]}"
        )
    return net


# --- signal plan ------------------------------------------------------------------------------

def controlled_links(net_file: Path) -> list[tuple[int, str, str]]:
    """(link index, approach arm, movement letter) of every signal-controlled connection."""
    links = []
    root = ET.parse(net_file).getroot()
    for c in root.iter("connection"):
        if c.get("tl") != JUNCTION_ID or c.get("linkIndex") is None:
            continue
        frm, to = c.get("from", ""), c.get("to", "")
        if frm.startswith(":") or not frm.endswith("_in"):
            continue
        approach, target = frm[:-3], to[:-4]
        movement = next(m for m in MOVEMENTS if movement_target(approach, m) == target)
        links.append((int(c.get("linkIndex")), approach, movement))
    if not links:
        raise ScenarioError(f"{net_file} has no signal-controlled connections at junction {JUNCTION_ID!r}")
    return sorted(links)


# Table II's green phases in their order: (approach arms, movement)
GREEN_PHASES = ((("N", "S"), "S"), (("N", "S"), "L"), (("E", "W"), "S"), (("E", "W"), "L"))


def fixed_time_phases(net_file: Path, plan: SignalPlan) -> list[tuple[float, str, str]]:
    """(duration, state, name) of the 4-phase plan: NS straight, NS left, EW straight, EW left.

    Each green is followed by amber and an all-red clearance; right turns are uncontrolled.
    """
    links = controlled_links(net_file)
    size = max(i for i, _, _ in links) + 1
    phases = []
    for arms, movement in GREEN_PHASES:
        green = plan.straight_green_s if movement == "S" else plan.left_green_s
        active = {i for i, a, m in links if a in arms and m == movement}

        def state(ch: str, active: set[int] = active) -> str:
            return "".join(ch if i in active else "r" for i in range(size))

        label = f"{''.join(arms)}_{'straight' if movement == 'S' else 'left'}"
        phases.append((green, state("G"), label))
        if plan.amber_s > 0:
            phases.append((plan.amber_s, state("y"), f"{label}_amber"))
        if plan.all_red_s > 0:
            phases.append((plan.all_red_s, "r" * size, f"{label}_allred"))
    return phases


def write_tl_program(net_file: Path, plan: SignalPlan, out_path: Path, *, actuated: bool = False) -> Path:
    """The 4-phase tlLogic: static (Table II's durations) or SUMO's gap-based actuated control,
    whose green phases last ``actuated_min_green_s``..``actuated_max_green_s`` (amber and all-red
    stay fixed) and whose detectors SUMO places itself on every lane a green phase serves."""
    root = ET.Element("additional")
    tl = ET.SubElement(root, "tlLogic", {
        "id": JUNCTION_ID, "type": "actuated" if actuated else "static",
        "programID": ACTUATED_PROGRAM_ID if actuated else FIXED_PROGRAM_ID, "offset": "0"})
    if actuated:
        for key, value in (("max-gap", plan.max_gap_s), ("detector-gap", plan.detector_gap_s),
                           ("passing-time", plan.passing_time_s)):
            ET.SubElement(tl, "param", {"key": key, "value": f"{value:g}"})
    for duration, state, name in fixed_time_phases(net_file, plan):
        attrs = {"duration": f"{duration:g}", "state": state, "name": name}
        if actuated and "G" in state:
            attrs.update(duration=f"{plan.actuated_min_green_s:g}", minDur=f"{plan.actuated_min_green_s:g}",
                         maxDur=f"{plan.actuated_max_green_s:g}")
        ET.SubElement(tl, "phase", attrs)
    _write_xml(root, out_path)
    return out_path


# --- demand -----------------------------------------------------------------------------------

def sample_headways(rng: np.random.Generator, mean_s: float, count: int, min_headway_s: float) -> np.ndarray:
    """Eq. 1: headways ~ N(mean, 1 s), clipped below at ``min_headway_s`` (keeps departures increasing)."""
    return np.maximum(rng.normal(mean_s, 1.0, size=count), min_headway_s)


def plan_departures(spec: ScenarioSpec) -> list[PlannedDeparture]:
    """Every departure of the scenario, sorted by (time, id). Deterministic in ``spec.seed``."""
    rng = np.random.default_rng(spec.seed)
    out: list[PlannedDeparture] = []
    for arm in ARMS:
        for movement in MOVEMENTS:
            mean_s = 3600.0 / spec.movement_rate_veh_per_h(movement)
            lanes = movement_lanes(spec.lanes_per_direction, movement)
            target = movement_target(arm, movement)
            times: list[float] = []
            t = 0.0
            while True:  # draw in chunks until the horizon is passed
                chunk = sample_headways(rng, mean_s, 256, spec.min_headway_s)
                cum = t + np.cumsum(chunk)
                keep = cum[cum < spec.duration_s]
                times.extend(keep.tolist())
                if keep.size < cum.size:
                    break
                t = float(cum[-1])
            lane_choice = rng.integers(0, len(lanes), size=len(times))
            for k, (depart, li) in enumerate(zip(times, lane_choice, strict=True)):
                # round to the step so the schedule is exactly what SUMO sees
                depart_q = round(round(depart / spec.step_length_s) * spec.step_length_s, 6)
                out.append(PlannedDeparture(
                    vehicle_id=f"{arm}{movement}.{k}", depart_s=depart_q, approach=arm, movement=movement,
                    depart_lane=lanes[int(li)][0], route_edges=(f"{arm}_in", f"{target}_out"),
                ))
    out.sort(key=lambda d: (d.depart_s, d.vehicle_id))
    return out


def write_routes(spec: ScenarioSpec, out_path: Path) -> Path:
    root = ET.Element("routes")
    ET.SubElement(root, "vType", {
        "id": VTYPE_ID, "vClass": "passenger", "speedFactor": "1", "speedDev": "0",
        "lcSpeedGain": "0", "lcKeepRight": "0",
    })
    for arm in ARMS:
        for movement in MOVEMENTS:
            target = movement_target(arm, movement)
            ET.SubElement(root, "route", {"id": f"r_{arm}{movement}", "edges": f"{arm}_in {target}_out"})
    for d in plan_departures(spec):
        ET.SubElement(root, "vehicle", {
            "id": d.vehicle_id, "type": VTYPE_ID, "route": f"r_{d.approach}{d.movement}",
            "depart": f"{d.depart_s:.2f}", "departLane": str(d.depart_lane), "departSpeed": "max",
        })
    _write_xml(root, out_path)
    return out_path


def load_departures(route_file: Path) -> list[PlannedDeparture]:
    """Parse a route file written by ``write_routes`` back into PlannedDepartures."""
    try:
        root = ET.parse(route_file).getroot()
    except (OSError, ET.ParseError) as exc:
        raise ScenarioError(f"cannot read route file {route_file}: {exc}") from exc
    routes = {r.get("id"): tuple(r.get("edges", "").split()) for r in root.iter("route")}
    out = []
    for v in root.iter("vehicle"):
        rid = v.get("route", "")
        edges = routes.get(rid, ())
        approach, movement = rid[2:3], rid[3:4]
        out.append(PlannedDeparture(
            vehicle_id=v.get("id", ""), depart_s=float(v.get("depart", "nan")), approach=approach,
            movement=movement, depart_lane=int(v.get("departLane", "0")),
            route_edges=(edges[0], edges[-1]) if edges else ("", ""),
        ))
    return out


# --- cache ------------------------------------------------------------------------------------

CACHE_ENV = "DSIP_SCENARIO_CACHE"
_DONE_MARKER = "scenario.json"


def default_cache_dir() -> Path:
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "dsip-ros" / "scenarios"


def _files_in(directory: Path, spec: ScenarioSpec) -> ScenarioFiles:
    extra = (directory / "tls.add.xml",) if spec.signal_program else ()
    return ScenarioFiles(net_file=directory / "net.net.xml", route_file=directory / "routes.rou.xml",
                         additional_files=extra, spec=spec, directory=directory)


def generate_scenario(spec: ScenarioSpec, cache_dir: Path | None = None) -> ScenarioFiles:
    """Files for ``spec``, from the cache when present; safe when several processes race."""
    root = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    final = root / spec.cache_key()
    if (final / _DONE_MARKER).exists():
        return _files_in(final, spec)
    try:
        root.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=root))
    except OSError as exc:
        raise ScenarioError(f"cannot create scenario cache under {root}: {exc}; set {CACHE_ENV}") from exc
    try:
        net = build_network(spec, tmp)
        write_routes(spec, tmp / "routes.rou.xml")
        if spec.signal_program:
            write_tl_program(net, spec.signal_plan, tmp / "tls.add.xml",
                             actuated=spec.controller == "actuated")
        meta = {"generator": GENERATOR_VERSION, "spec": asdict(spec)}
        (tmp / _DONE_MARKER).write_text(json.dumps(meta, indent=2, sort_keys=True))
        try:
            os.rename(tmp, final)
        except OSError:
            # another process won the race (final exists and is non-empty): use theirs
            if not (final / _DONE_MARKER).exists():
                raise
    except OSError as exc:
        raise ScenarioError(f"cannot write scenario files under {root}: {exc}") from exc
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return _files_in(final, spec)
