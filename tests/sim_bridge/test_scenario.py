"""Scenario generator: demand (eq. 1, Table I), lanes per movement, signal plan, cache."""

from __future__ import annotations

import math
import threading
import xml.etree.ElementTree as ET
from collections import Counter, defaultdict

import numpy as np
import pytest

from sim_bridge import scenario as sc
from sim_bridge.controllers import PROFILES, controller_profile
from sim_bridge.errors import ScenarioError
from sim_bridge.scenario import (
    ARMS,
    CONTROLLERS,
    DENSITIES,
    MOVEMENTS,
    ScenarioSpec,
    SignalPlan,
    fixed_time_phases,
    generate_scenario,
    load_departures,
    movement_lanes,
    movement_target,
    plan_departures,
)


def _clipped_normal_mean(mu: float, sigma: float, c: float) -> float:
    """E[max(X, c)] for X ~ N(mu, sigma^2)."""
    z = (mu - c) / sigma
    pdf = math.exp(-0.5 * z * z) / math.sqrt(2 * math.pi)
    cdf = 0.5 * (1 + math.erf(z / math.sqrt(2)))
    return c + sigma * pdf + (mu - c) * cdf


def _streams(deps) -> dict[tuple[str, str], np.ndarray]:
    out = defaultdict(list)
    for d in deps:
        out[(d.approach, d.movement)].append(d.depart_s)
    return {k: np.array(v) for k, v in out.items()}


# --- spec ------------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs", [
    {"lanes_per_direction": 0}, {"lanes_per_direction": 6}, {"density": "Huge"}, {"seed": -1},
    {"duration_s": 0.0}, {"controller": "magic"}, {"approach_length_m": float("nan")},
    {"step_length_s": 0.0}, {"min_headway_s": 0.0},
])
def test_spec_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        ScenarioSpec(**kwargs)


def test_layout_presets_are_two_way_lane_counts():
    assert [ScenarioSpec.from_layout(k).lanes_per_direction for k in (4, 6, 8)] == [2, 3, 4]
    assert ScenarioSpec.from_layout(8).layout == 8
    with pytest.raises(ValueError, match="layout"):
        ScenarioSpec.from_layout(5)


def test_cache_key_depends_on_every_parameter():
    base = ScenarioSpec()
    variants = [ScenarioSpec(seed=1), ScenarioSpec(density="MaxD"), ScenarioSpec(controller="dsip"),
                ScenarioSpec(approach_length_m=150.0), ScenarioSpec(lanes_per_direction=3),
                ScenarioSpec(signal_plan=SignalPlan(amber_s=4.0)), ScenarioSpec(demand_scale=0.5)]
    keys = {v.cache_key() for v in variants}
    assert base.cache_key() not in keys and len(keys) == len(variants)
    assert ScenarioSpec().cache_key() == base.cache_key()


def test_controller_profiles_cover_every_controller():
    assert set(PROFILES) == set(CONTROLLERS)
    assert controller_profile("fixed-time").signal_program
    assert controller_profile("dsip").planner_driven
    with pytest.raises(ValueError):
        controller_profile("nope")


# --- movements -------------------------------------------------------------------------------

def test_movement_targets_right_hand_traffic():
    # from the north arm (heading south): right is west, left is east
    assert [movement_target("N", m) for m in ("R", "S", "L")] == ["W", "S", "E"]
    assert [movement_target("E", m) for m in ("R", "S", "L")] == ["N", "W", "S"]
    for arm in ARMS:
        assert {movement_target(arm, m) for m in MOVEMENTS} == set(ARMS) - {arm}


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_movement_lanes_are_dedicated(n):
    lanes = {m: movement_lanes(n, m) for m in MOVEMENTS}
    assert all(0 <= a < n and 0 <= b < n for pairs in lanes.values() for a, b in pairs)
    assert lanes["R"][0][0] == 0                         # right turns from the rightmost lane
    assert lanes["L"][0][0] == n - 1                     # left turns from the leftmost lane
    if n >= 3:
        straight_lanes = {a for a, _ in lanes["S"]}
        assert straight_lanes == set(range(1, n - 1))
        used = [a for pairs in lanes.values() for a, _ in pairs]
        assert sorted(used) == list(range(n))           # each lane serves exactly one movement
    if n >= 2:
        # right turns (always green) own exit lane 0
        assert all(b != 0 for m in ("S", "L") for _, b in lanes[m])


# --- demand ----------------------------------------------------------------------------------

def test_departures_sorted_deterministic_and_seeded():
    spec = ScenarioSpec(duration_s=600.0, seed=3)
    a, b = plan_departures(spec), plan_departures(spec)
    assert a == b
    times = [d.depart_s for d in a]
    assert times == sorted(times)
    assert all(0 <= t < 600.0 for t in times)
    assert plan_departures(ScenarioSpec(duration_s=600.0, seed=4)) != a
    assert len({d.vehicle_id for d in a}) == len(a)


def test_departure_lanes_and_routes_match_movements():
    spec = ScenarioSpec(lanes_per_direction=4, duration_s=300.0)
    for d in plan_departures(spec):
        allowed = {a for a, _ in movement_lanes(4, d.movement)}
        assert d.depart_lane in allowed
        assert d.route_edges == (f"{d.approach}_in", f"{movement_target(d.approach, d.movement)}_out")


@pytest.mark.parametrize("n, density", [(2, "MedD"), (3, "LowD"), (4, "MinD")])
def test_demand_matches_table_one_over_a_long_horizon(n, density):
    """Where clipping at 0.1 s is negligible the realised rate is n * d (eq. 1) within sampling error."""
    horizon = 40_000.0
    spec = ScenarioSpec(lanes_per_direction=n, density=density, duration_s=horizon)
    streams = _streams(plan_departures(spec))
    assert len(streams) == 12
    for (_, movement), times in streams.items():
        rate = spec.movement_rate_veh_per_h(movement)
        mean_h = 3600.0 / rate
        expected = horizon / _clipped_normal_mean(mean_h, 1.0, spec.min_headway_s)
        assert abs(expected - horizon / mean_h) / (horizon / mean_h) < 0.01   # clipping is negligible here
        sd = math.sqrt(horizon / mean_h ** 3)          # renewal process count sd, headway sd = 1 s
        assert abs(times.size - expected) < 5 * sd, (movement, times.size, expected)


def test_demand_scaling_per_movement_gives_table_one_per_lane():
    spec = ScenarioSpec(lanes_per_direction=4, density="MedD", demand_scaling="lanes-per-movement")
    assert [spec.movement_rate_veh_per_h(m) for m in ("L", "S", "R")] == [384.0, 2 * 768.0, 384.0]
    default = ScenarioSpec(lanes_per_direction=4, density="MedD")
    assert [default.movement_rate_veh_per_h(m) for m in ("L", "S", "R")] == [4 * 384.0, 4 * 768.0, 4 * 384.0]
    assert spec.cache_key() != default.cache_key()
    with pytest.raises(ValueError, match="demand_scaling"):
        ScenarioSpec(demand_scaling="per-vibes")


@pytest.mark.parametrize("scale", [0.04, 2.1, float("nan"), float("inf"), -1.0, True, "1"])
def test_demand_scale_outside_its_range_is_refused_naming_value_and_range(scale):
    with pytest.raises(ValueError, match=r"demand_scale .*0\.05\.\.2.*got") as info:
        ScenarioSpec(demand_scale=scale)
    assert repr(scale) in str(info.value)


def test_demand_scale_multiplies_every_movement_rate():
    for reading in sc.DEMAND_SCALINGS:
        table = ScenarioSpec(lanes_per_direction=3, density="HigD", demand_scaling=reading)
        for scale in (sc.DEMAND_SCALE_RANGE[0], 0.25, 1.5, sc.DEMAND_SCALE_RANGE[1]):
            scaled = ScenarioSpec(lanes_per_direction=3, density="HigD", demand_scaling=reading,
                                  demand_scale=scale)
            for m in MOVEMENTS:
                assert scaled.movement_rate_veh_per_h(m) == pytest.approx(
                    scale * table.movement_rate_veh_per_h(m))
    # an integer scale is the same scenario as its float (one cache entry)
    assert ScenarioSpec(demand_scale=1).cache_key() == ScenarioSpec().cache_key()
    assert isinstance(ScenarioSpec(demand_scale=1).demand_scale, float)


def test_a_quarter_of_the_demand_plans_a_quarter_of_the_departures():
    full = plan_departures(ScenarioSpec(density="MedD", duration_s=1000.0))
    quarter = plan_departures(ScenarioSpec(density="MedD", duration_s=1000.0, demand_scale=0.25))
    assert len(full) > 3000       # 4 approaches x (768 + 1536 + 768) veh/h over 1000 s
    assert len(quarter) / len(full) == pytest.approx(0.25, abs=0.05)
    assert {(d.approach, d.movement) for d in quarter} == {(a, m) for a in ARMS for m in MOVEMENTS}


def test_left_straight_right_is_one_two_one():
    spec = ScenarioSpec(lanes_per_direction=3, density="MinD", duration_s=40_000)
    streams = _streams(plan_departures(spec))
    per_movement = Counter()
    for (_, movement), times in streams.items():
        per_movement[movement] += times.size
    assert per_movement["S"] / per_movement["L"] == pytest.approx(2.0, rel=0.03)
    assert per_movement["S"] / per_movement["R"] == pytest.approx(2.0, rel=0.03)


def test_clipped_headways_follow_the_clipped_normal():
    """At 8-lane MaxD eq. 1's mean headway (0.75 s) is within 1 s sd of 0: clipping at 0.1 s lowers
    the realised straight demand to mean/E[max(X, 0.1)] of nominal, which this test pins down."""
    spec = ScenarioSpec(lanes_per_direction=4, density="MaxD", duration_s=20_000)
    times = _streams(plan_departures(spec))[("N", "S")]
    headways = np.diff(times)
    mean_h = 3600.0 / spec.movement_rate_veh_per_h("S")
    expected = _clipped_normal_mean(mean_h, 1.0, 0.1)
    assert expected > mean_h * 1.15                      # a real bias ...
    assert headways.mean() == pytest.approx(expected, abs=5 * 1.0 / math.sqrt(headways.size) + 0.01)
    assert headways.min() >= 0.1 - 0.05 - 1e-9          # ... and no headway below the clip (+ rounding)


# --- generated files -------------------------------------------------------------------------

def test_generate_writes_loadable_files(make_scenario):
    files = make_scenario(lanes_per_direction=2, duration_s=120.0)
    assert files.net_file.exists() and files.route_file.exists()
    assert len(files.additional_files) == 1 and files.additional_files[0].exists()
    deps = load_departures(files.route_file)
    assert [d.depart_s for d in deps] == sorted(d.depart_s for d in deps)
    assert deps == plan_departures(files.spec)
    root = ET.parse(files.route_file).getroot()
    vtype = root.find("vType")
    assert vtype.get("speedFactor") == "1" and vtype.get("speedDev") == "0"


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5])
def test_every_lane_count_builds(make_scenario, n):
    for controller in ("fixed-time", "dsip"):
        files = make_scenario(lanes_per_direction=n, duration_s=60.0, controller=controller)
        root = ET.parse(files.net_file).getroot()
        assert len(files.additional_files) == (1 if controller == "fixed-time" else 0)
        junction = next(j for j in root.iter("junction") if j.get("id") == "C")
        assert junction.get("type") == ("traffic_light" if controller == "fixed-time" else "unregulated")
        normal = [c for c in root.iter("connection") if not c.get("from", ":").startswith(":")]
        expected = sum(len(movement_lanes(n, m)) for m in MOVEMENTS) * 4
        assert len(normal) == expected                    # exactly our connections, no turnarounds
        widths = {float(ln.get("width")) for e in root.iter("edge") if not e.get("function")
                  for ln in e.iter("lane")}
        assert widths == {3.5}


def test_signal_plan_is_table_two(make_scenario):
    files = make_scenario(lanes_per_direction=3, duration_s=60.0)
    phases = fixed_time_phases(files.net_file, files.spec.signal_plan)
    assert sum(d for d, _, _ in phases) == pytest.approx(140.0)   # 2 * (20 + 40) + 4 * (3 + 2)
    greens = [(d, name) for d, _, name in phases if not name.endswith(("amber", "allred"))]
    assert greens == [(40.0, "NS_straight"), (20.0, "NS_left"), (40.0, "EW_straight"), (20.0, "EW_left")]
    root = ET.parse(files.net_file).getroot()
    links = {}
    for c in root.iter("connection"):
        if c.get("from", "").endswith("_in") and c.get("linkIndex") is not None:
            links[int(c.get("linkIndex"))] = (c.get("from")[0], c.get("dir"))
        if c.get("dir") == "r" and c.get("from", "").endswith("_in"):
            assert c.get("tl") is None                      # right turns are uncontrolled: always green
    green_count = Counter()
    for _, state, name in phases:
        for i, ch in enumerate(state):
            if ch == "G":
                green_count[i] += 1
                arm, direction = links[i]
                assert direction == ("s" if "straight" in name else "l")
                assert arm in name.split("_")[0]
    assert sorted(green_count) == sorted(links) and set(green_count.values()) == {1}


def test_cache_is_reused(scenario_cache, monkeypatch):
    spec = ScenarioSpec(lanes_per_direction=2, duration_s=90.0, seed=11)
    first = generate_scenario(spec, cache_dir=scenario_cache)
    calls = []
    monkeypatch.setattr(sc, "build_network", lambda *a, **k: calls.append(a))
    second = generate_scenario(spec, cache_dir=scenario_cache)
    assert calls == [] and second.directory == first.directory
    assert first.directory.name == spec.cache_key()


def test_cache_dir_from_environment(monkeypatch, tmp_path):
    monkeypatch.setenv(sc.CACHE_ENV, str(tmp_path / "c"))
    assert sc.default_cache_dir() == tmp_path / "c"


def test_concurrent_generation_is_safe(tmp_path):
    spec = ScenarioSpec(lanes_per_direction=2, duration_s=60.0, seed=5)
    results, errors = [], []

    def work():
        try:
            results.append(generate_scenario(spec, cache_dir=tmp_path))
        except Exception as exc:  # collected for the assert below
            errors.append(exc)

    threads = [threading.Thread(target=work) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert {r.directory for r in results} == {tmp_path / spec.cache_key()}
    assert [p.name for p in tmp_path.iterdir()] == [spec.cache_key()]   # no temp dirs left behind


def test_netconvert_failure_is_a_scenario_error(tmp_path, monkeypatch):
    monkeypatch.setattr(sc, "netconvert_binary", lambda: tmp_path / "no-such-netconvert")
    with pytest.raises(ScenarioError, match="netconvert"):
        generate_scenario(ScenarioSpec(duration_s=60.0, seed=99), cache_dir=tmp_path)
    assert list(tmp_path.iterdir()) == []


def test_densities_are_table_one():
    assert [(d.left_right_veh_per_h_lane, d.straight_veh_per_h_lane) for d in DENSITIES.values()] == [
        (240, 480), (300, 600), (384, 768), (480, 960), (600, 1200)]
