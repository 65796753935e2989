import pytest

from dsip_ros.commands.bench_planner import bench_setting
from planner_node.config import PlannerConfig
from planner_node.query import Planner
from tests.planner_node.planner_doubles import SpeedScaleDouble


@pytest.mark.integration
def test_bench_setting_times_real_queries_on_generated_traffic_and_reports_their_stages():
    # real SUMO traffic (libsumo), the real planner around a fast stand-in for the diffusion sampler
    planner = Planner(PlannerConfig(use_cbs=False), SpeedScaleDouble())
    r = bench_setting(4, "MedD", warmup_s=10.0, queries=3, seed=0, planner=planner)
    assert r["queries"] == 3 and r["active_vehicles_mean"] > 0
    lat = r["latency_ms"]
    assert set(lat) == {"p50", "p95", "p99", "max"}
    assert 0 < lat["p50"] <= lat["p95"] <= lat["p99"] <= lat["max"]
    assert {"confirm", "root_sample", "cbs", "fallback_verify"} == set(r["stage_ms_p50"])
    # each stage is part of a query: no stage's median can exceed the slowest query
    assert all(0 <= ms <= lat["max"] for ms in r["stage_ms_p50"].values())


@pytest.mark.integration
def test_plans_digest_names_the_plans_not_the_timing():
    """The same planner on the same traffic gives the same ``plans_sha256``; other plans, another."""
    def digest(config: PlannerConfig, seed: int = 0) -> str:
        r = bench_setting(4, "MedD", warmup_s=10.0, queries=3, seed=seed,
                          planner=Planner(config, SpeedScaleDouble()))
        assert r["queries"] == 3
        return r["plans_sha256"]

    base = digest(PlannerConfig(use_cbs=False))
    assert len(base) == 64
    assert digest(PlannerConfig(use_cbs=False)) == base
    assert digest(PlannerConfig(use_cbs=False), seed=1) != base       # other traffic, other plans
