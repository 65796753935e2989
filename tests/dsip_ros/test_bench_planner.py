import pytest

from dsip_ros.commands.bench_planner import bench_setting
from planner_node.config import PlannerConfig
from planner_node.query import Planner
from tests.planner_node.planner_doubles import ProfileDouble


def _planner(config: PlannerConfig) -> Planner:
    """The real planner around a fast stand-in for the diffusion sampler."""
    return Planner(config, profile_sampler=ProfileDouble())


@pytest.mark.integration
def test_bench_setting_times_real_queries_on_generated_traffic_and_reports_their_stages():
    # real SUMO traffic (libsumo), the real planner around a fast stand-in for the diffusion sampler
    planner = _planner(PlannerConfig(use_cbs=False))
    r = bench_setting(4, "MedD", warmup_s=10.0, queries=3, seed=0, planner=planner)
    assert r["queries"] == 3 and r["active_vehicles_mean"] > 0
    lat = r["latency_ms"]
    assert set(lat) == {"p50", "p95", "p99", "max"}
    assert 0 < lat["p50"] <= lat["p95"] <= lat["p99"] <= lat["max"]
    assert {"confirm", "windows", "sample", "cbs", "fallback_verify"} == set(r["stage_ms_p50"])
    # each stage is part of a query: no stage's median can exceed the slowest query
    assert all(0 <= ms <= lat["max"] for ms in r["stage_ms_p50"].values())
    # the queries' CPU time: positive, and no query used more CPU than its wall time (plus the
    # clocks' resolution)
    assert r["cpu_ms"]["p50"] > 0 and r["cpu_ms"]["max"] <= lat["max"] + 1.0


@pytest.mark.integration
def test_plans_digest_names_the_plans_not_the_timing():
    """The same planner on the same traffic gives the same ``plans_sha256``; other plans, another."""
    def digest(config: PlannerConfig, seed: int = 0) -> str:
        r = bench_setting(4, "MedD", warmup_s=10.0, queries=3, seed=seed,
                          planner=_planner(config))
        assert r["queries"] == 3
        return r["plans_sha256"]

    base = digest(PlannerConfig(use_cbs=False))
    assert len(base) == 64
    assert digest(PlannerConfig(use_cbs=False)) == base
    assert digest(PlannerConfig(use_cbs=False), seed=1) != base       # other traffic, other plans


def _write_traffic_bag(path, snaps, imap=None, custom=None):
    """A bag as `dsip run --record` writes one: the latched map, then a states message a step."""
    from rclpy.serialization import serialize_message

    from dsip_ros import conversions, topics
    from dsip_ros.bag.metadata import TopicInfo
    from dsip_ros.bag.writer import BagWriter

    with BagWriter(path, custom_data=custom or {}) as w:
        w.add_topic(TopicInfo(topics.VEHICLE_STATES, "dsip_msgs/msg/VehicleStateArray"))
        if imap is not None:
            w.add_topic(TopicInfo(topics.MAP, "dsip_msgs/msg/IntersectionMap"))
            w.write(topics.MAP, serialize_message(conversions.map_to_msg(imap)), 1)
        for s in snaps:
            ns = 10 + round(s.time_s * 1e9)
            w.write(topics.VEHICLE_STATES, serialize_message(conversions.snapshot_to_msg(s)), ns)


def _through_cdr(value, to_msg, from_msg):
    from rclpy.serialization import deserialize_message, serialize_message

    msg = to_msg(value)
    return from_msg(deserialize_message(serialize_message(msg), type(msg)))


def _steps(n):
    from tests.planner_node.planner_doubles import snapshot, south, west

    return [snapshot(west("a", -60.0 + 1.0 * k), south("b", -70.0 + 0.9 * k), west("c", -80.0 + 0.8 * k),
                     step=k) for k in range(n)]


def test_bench_on_a_bag_plans_its_recorded_states_as_the_generated_bench_does(tmp_path):
    """The planning steps after the warm-up, the bag's map, its layout and density: the same
    plans (digest) and vehicles as planning those states directly."""
    from dsip_ros import conversions
    from dsip_ros.commands.bench_planner import bench_bag, plan_snapshots
    from tests.planner_node.planner_doubles import crossing_map

    snaps = _steps(40)
    _write_traffic_bag(tmp_path / "run", snaps, crossing_map(), {"layout": "4", "density": "MedD"})
    config = PlannerConfig(use_cbs=False)
    r = bench_bag(tmp_path / "run", warmup_s=1.0, queries=5, planner=_planner(config))
    chosen = [s for s in snaps if s.step % 4 == 0 and s.time_s >= 1.0][:5]
    assert [s.step for s in chosen] == [12, 16, 20, 24, 28]
    # what the planner node sees: the map and states through CDR (float32 fields, ns stamps)
    chosen = [_through_cdr(s, conversions.snapshot_to_msg, conversions.snapshot_from_msg) for s in chosen]
    imap = _through_cdr(crossing_map(), conversions.map_to_msg, conversions.map_from_msg)
    assert imap != crossing_map()
    want = plan_snapshots(_planner(config), imap, chosen)
    assert r["queries"] == 5 and r["plans_sha256"] == want["plans_sha256"]
    assert r["active_vehicles_mean"] == 3.0 and r["layout"] == 4 and r["density"] == "MedD"
    assert r["source"] == f"bag:{tmp_path / 'run'}"
    assert (r["demand_scale"], r["demand_reading"]) == (1.0, "lanes-per-direction")   # recorded before
    other = plan_snapshots(_planner(config), imap, chosen[1:])
    assert other["plans_sha256"] != r["plans_sha256"]                 # the digest sees the states


def test_bag_demand_comes_from_the_custom_data():
    from dsip_ros.commands.bench_planner import bag_demand

    assert bag_demand({"density": "LowD", "demand_scale": "0.5", "demand_reading": "lanes-per-movement"}) == {
        "demand_scale": 0.5, "demand_reading": "lanes-per-movement"}
    assert bag_demand({"density": "LowD"}) == {"demand_scale": 1.0, "demand_reading": "lanes-per-direction"}
    assert bag_demand({}) == {"demand_scale": None, "demand_reading": None}


def test_bench_on_a_bag_without_map_or_states_or_at_all_is_a_clear_error(tmp_path):
    from dsip_ros.commands.bench_planner import BagTrafficError, bag_traffic
    from tests.planner_node.planner_doubles import crossing_map

    _write_traffic_bag(tmp_path / "nomap", _steps(8))
    with pytest.raises(BagTrafficError, match=r"no /dsip/map message.*dsip run --record"):
        bag_traffic(tmp_path / "nomap", every=4, warmup_s=0.0, queries=3)
    _write_traffic_bag(tmp_path / "short", _steps(8), crossing_map())
    with pytest.raises(BagTrafficError, match="no /dsip/vehicle_states message of a planning step after 5 s"):
        bag_traffic(tmp_path / "short", every=4, warmup_s=5.0, queries=3)
    with pytest.raises(BagTrafficError, match="no bag at"):
        bag_traffic(tmp_path / "missing", every=4, warmup_s=0.0, queries=3)


def test_bench_cli_refuses_a_bag_with_generated_settings(tmp_path, capsys):
    from dsip_ros.cli import main

    assert main(["bench", "planner", "--bag", str(tmp_path / "b"), "--layouts", "4"]) != 0
    assert "leave out --layouts and --densities" in capsys.readouterr().err
    assert main(["bench", "planner", "--bag", str(tmp_path / "b"), "--demand-scales", "0.5"]) != 0
    assert "--demand-scales" in capsys.readouterr().err
    assert main(["bench", "planner", "--bag", str(tmp_path / "missing"), "--queries", "2"]) != 0
    err = capsys.readouterr().err
    assert "cannot bench on the bag" in err and "no bag at" in err


def test_idle_sleeps_before_every_query_and_plans_the_same(tmp_path):
    from dsip_ros.commands.bench_planner import plan_snapshots
    from tests.planner_node.planner_doubles import crossing_map

    snaps = [s for s in _steps(20) if s.step % 4 == 0]
    config = PlannerConfig(use_cbs=False)
    naps = []
    idle = plan_snapshots(_planner(config), crossing_map(), snaps, idle_s=0.25,
                          sleep=naps.append)
    assert naps == [0.25] * len(snaps)
    busy = plan_snapshots(_planner(config), crossing_map(), snaps,
                          sleep=naps.append)
    assert len(naps) == len(snaps)          # no sleep by default
    assert idle["plans_sha256"] == busy["plans_sha256"]
    for bad in (-1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="idle_s"):
            plan_snapshots(_planner(config), crossing_map(), snaps, idle_s=bad)


def test_bench_cli_refuses_a_negative_idle(tmp_path, capsys):
    from dsip_ros.cli import main

    assert main(["bench", "planner", "--bag", str(tmp_path / "b"), "--idle", "-0.5"]) != 0
    assert "--idle must be a number of seconds >= 0" in capsys.readouterr().err


def test_bench_cli_takes_planner_params_and_refuses_bad_ones(tmp_path, capsys):
    """``--planner-param`` reaches the planner (its value in the JSON's config, and it changes the
    plans), and a misspelt one stops the bench with the setting it most resembles."""
    import json

    from dsip_ros.cli import main
    from tests.planner_node.planner_doubles import crossing_map

    assert main(["bench", "planner", "--bag", str(tmp_path / "b"),
                 "--planner-param", "window_polcy:=fcfs"]) != 0
    assert "unknown planner parameter window_polcy (did you mean window_policy" in capsys.readouterr().err
    _write_traffic_bag(tmp_path / "run", _steps(40), crossing_map(), {"layout": "4", "density": "MedD"})
    digests = {}
    for rule in ("window_margin_s:=0.6", "window_margin_s:=3.0"):
        assert main(["bench", "planner", "--bag", str(tmp_path / "run"), "--warmup", "1", "--queries", "2",
                     "--no-cbs", "--deterministic", "--planner-param", rule, "--json"]) == 0
        out = json.loads(capsys.readouterr().out)
        assert out["config"]["planner_params"] == {"window_margin_s": float(rule.split(":=")[1])}
        digests[rule] = out["results"][0]["plans_sha256"]
    assert digests["window_margin_s:=0.6"] != digests["window_margin_s:=3.0"]
