"""Run configuration: validation with clear reasons, and the round trip to node parameters."""

from __future__ import annotations

from pathlib import Path

import pytest

from dsip_ros import config as c


def test_defaults_are_valid_and_derived_values() -> None:
    s = c.ScenarioChoice()
    assert (s.layout, s.density, s.controller, s.duration_s) == (4, "MedD", "fixed-time", 300.0)
    assert s.lanes_per_direction == 2 and s.num_steps == 3000 and not s.planner_driven
    assert c.ScenarioChoice(layout=8, controller="dsip").lanes_per_direction == 4
    assert c.ScenarioChoice(controller="dsip").planner_driven


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"layout": 5}, "layout"),
        ({"density": "medd"}, "density"),
        ({"controller": "rl"}, "controller"),
        ({"seed": -1}, "seed"),
        ({"seed": 1.5}, "seed"),
        ({"duration_s": 0.0}, "duration_s"),
        ({"duration_s": float("nan")}, "duration_s"),
        ({"duration_s": 0.01}, "step"),
        ({"demand_scale": 0.04}, r"demand_scale .*0\.05\.\.2.*got 0\.04"),
        ({"demand_scale": 2.1}, r"demand_scale .*0\.05\.\.2.*got 2\.1"),
        ({"demand_scale": float("nan")}, r"demand_scale .*got nan"),
        ({"demand_scale": "1"}, "demand_scale"),
        ({"demand_reading": "per-lane"}, "demand_reading"),
    ],
)
def test_bad_scenarios_name_the_field(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        c.ScenarioChoice(**kwargs)


def test_bad_bridge_and_host_settings() -> None:
    s = c.ScenarioChoice()
    with pytest.raises(ValueError, match="sync"):
        c.BridgeConfig(scenario=s, out_dir=Path("x"), sync="fast")
    with pytest.raises(ValueError, match="lockstep_timeout_s"):
        c.BridgeConfig(scenario=s, out_dir=Path("x"), lockstep_timeout_s=-1.0)
    with pytest.raises(ValueError, match="host_index"):
        c.HostConfig(host_index=2, num_hosts=2)
    with pytest.raises(ValueError, match="executor_hosts"):
        c.RunConfig(scenario=s, out_dir=Path("x"), executor_hosts=0)


def test_expected_subscribers_count_hosts_planner_and_recorder() -> None:
    run = c.RunConfig(scenario=c.ScenarioChoice(controller="dsip"), out_dir=Path("o"),
                      executor_hosts=3, record=True)
    assert run.expected_subscribers == 5
    assert run.bridge_config().expected_subscribers == 5
    plain = c.RunConfig(scenario=c.ScenarioChoice(), out_dir=Path("o"))
    assert plain.expected_subscribers == 1
    h = run.host_config(2)
    assert (h.host_index, h.num_hosts, h.controller, h.planner_driven) == (2, 3, "dsip", True)
    assert 0 < h.plan_wait_s < run.lockstep_timeout_s


def test_bridge_config_round_trips_through_flat_parameters() -> None:
    run = c.RunConfig(scenario=c.ScenarioChoice(layout=6, density="HigD", seed=7, duration_s=42.0),
                      out_dir=Path("/tmp/r un"), sync="realtime", executor_hosts=2)
    cfg = run.bridge_config()
    values = c.bridge_param_values(cfg)
    assert isinstance(values["duration_s"], float) and isinstance(values["lockstep_timeout_s"], float)
    assert c.BridgeConfig.from_mapping(values) == cfg
    with pytest.raises(ValueError, match="unknown bridge settings: bogus"):
        c.BridgeConfig.from_mapping({**values, "bogus": 1})


def test_demand_reaches_the_bridge_as_parameters_and_names_the_run() -> None:
    from sim_bridge import scenario

    assert c.DEMAND_SCALE_RANGE == scenario.DEMAND_SCALE_RANGE
    assert c.DEMAND_READINGS == scenario.DEMAND_SCALINGS
    s = c.ScenarioChoice(density="LowD", demand_scale=0.25, demand_reading="lanes-per-movement")
    run = c.RunConfig(scenario=s, out_dir=Path("o"))
    values = c.bridge_param_values(run.bridge_config())
    assert (values["demand_scale"], values["demand_reading"]) == (0.25, "lanes-per-movement")
    assert c.BridgeConfig.from_mapping(values).scenario == s
    # ROS hands an integer parameter over as an int: the same scenario as its float
    assert c.BridgeConfig.from_mapping({**values, "demand_scale": 1}).scenario.demand_scale == 1.0
    args = c.ros_param_args(values)
    assert "demand_scale:=0.25" in args and "demand_reading:=lanes-per-movement" in args
    assert s.label() == "layout4-LowD-fixed-time-seed0-x0.25-per-movement"
    assert c.ScenarioChoice().label() == "layout4-MedD-fixed-time-seed0"
    assert c.demand_suffix(0.1 + 0.2, "lanes-per-direction") != c.demand_suffix(0.3, "lanes-per-direction")
    recorded = run.to_json_dict()
    assert (recorded["demand_scale"], recorded["demand_reading"]) == (0.25, "lanes-per-movement")
    assert (c.RunConfig(scenario=c.ScenarioChoice(), out_dir=Path("o")).to_json_dict()["demand_scale"]
            == 1.0)


def test_ros_param_args_types() -> None:
    args = c.ros_param_args({"a": True, "b": 2, "c": 2.0, "d": "MedD", "e": "/x y", "f": ""})
    assert args[0] == "--ros-args"
    assert args[1:] == ["-p", "a:=true", "-p", "b:=2", "-p", "c:=2.0", "-p", "d:=MedD",
                        "-p", "e:='/x y'", "-p", "f:=''"]


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("use_cbs:=false", ("use_cbs", False)),
        ("use_cbs:=True", ("use_cbs", True)),
        ("torch_threads:=2", ("torch_threads", 2)),
        ("cbs_budget_s:=0.25", ("cbs_budget_s", 0.25)),
        ("cbs_budget_s:=1e-1", ("cbs_budget_s", 0.1)),
        ("window_policy:=fcfs", ("window_policy", "fcfs")),
        ("profile_checkpoint:=/tmp/a b.pt", ("profile_checkpoint", "/tmp/a b.pt")),
        ("profile_checkpoint:='1'", ("profile_checkpoint", "1")),
        ('profile_checkpoint:="true"', ("profile_checkpoint", "true")),
        ("profile_checkpoint:=", ("profile_checkpoint", "")),
        ("window_policy:=nan", ("window_policy", "nan")),
    ],
)
def test_param_assignments_are_typed_as_ros_reads_them(text, expected) -> None:
    name, value = c.parse_param_assignment(text)
    assert (name, value) == expected and type(value) is type(expected[1])


@pytest.mark.parametrize("text", ["use_cbs=false", "use_cbs", ":=1", "use cbs:=1"])
def test_a_param_that_is_not_name_assign_value_is_refused(text) -> None:
    with pytest.raises(ValueError, match="NAME:=VALUE"):
        c.parse_param_assignment(text)


def test_ros_param_args_quote_strings_ros_would_read_as_numbers_and_refuse_quotes() -> None:
    args = c.ros_param_args({"a": "1", "b": "false", "c": "2.5", "d": "x"})
    assert args[1:] == ["-p", "a:='1'", "-p", "b:='false'", "-p", "c:='2.5'", "-p", "d:=x"]
    # every value reads back as what was given
    given = {"a": "1", "b": "false", "c": "2.5", "d": "x"}
    assert [c.parse_param_assignment(rule) for rule in args[2::2]] == list(given.items())
    with pytest.raises(ValueError, match="single quote"):
        c.ros_param_args({"out_dir": "/tmp/it's"})


def test_realtime_gives_the_planner_a_lead_and_a_deadline_that_leaves_time_for_transport() -> None:
    from planner_node.config import PlannerConfig

    assert PlannerConfig().query_deadline_s == c.PLANNER_QUERY_DEADLINE_S
    assert c.realtime_query_deadline_s(4, 1.0) == 0.25          # 0.4 s of lead less the margin
    assert c.realtime_query_deadline_s(4, 0.5) == 0.35          # never later than the planner's own
    assert c.realtime_query_deadline_s(4, 4.0) == c.MIN_QUERY_DEADLINE_S
    assert c.realtime_query_deadline_s(8, 1.0) == 0.35
    dsip = c.ScenarioChoice(controller="dsip")
    rt = c.RunConfig(scenario=dsip, out_dir=Path("o"), sync="realtime")
    assert rt.planner_param_values() == {"lead_steps": 4, "query_deadline_s": 0.25}
    slow = c.RunConfig(scenario=dsip, out_dir=Path("o"), sync="realtime", realtime_factor=0.8)
    assert slow.planner_param_values()["query_deadline_s"] == 0.35
    # what the user sets wins, and the deadline follows the user's lead
    mine = c.RunConfig(scenario=dsip, out_dir=Path("o"), sync="realtime",
                       planner_params=(("lead_steps", 2), ("use_cbs", False)))
    assert mine.planner_param_values() == {"lead_steps": 2, "use_cbs": False, "query_deadline_s": 0.05}
    no_lead = c.RunConfig(scenario=dsip, out_dir=Path("o"), sync="realtime",
                          planner_params=(("lead_steps", 0),))
    assert no_lead.planner_param_values() == {"lead_steps": 0}      # the planner's own deadline
    given = c.RunConfig(scenario=dsip, out_dir=Path("o"), sync="realtime",
                        planner_params=(("query_deadline_s", 0.3),))
    assert given.planner_param_values() == {"query_deadline_s": 0.3, "lead_steps": 4}
    assert c.RunConfig(scenario=dsip, out_dir=Path("o")).planner_param_values() == {}


def test_run_config_planner_params_are_checked() -> None:
    dsip = c.ScenarioChoice(controller="dsip")
    run = c.RunConfig(scenario=dsip, out_dir=Path("o"), planner_params=(("use_cbs", False),))
    assert run.to_json_dict()["planner_params"] == {"use_cbs": False}
    with pytest.raises(ValueError, match="planner-driven controller"):
        c.RunConfig(scenario=c.ScenarioChoice(), out_dir=Path("o"), planner_params=(("use_cbs", False),))
    with pytest.raises(ValueError, match="set by dsip run itself"):
        c.RunConfig(scenario=dsip, out_dir=Path("o"), planner_params=(("out_dir", "/tmp"),))
    with pytest.raises(ValueError, match="twice"):
        c.RunConfig(scenario=dsip, out_dir=Path("o"), planner_params=(("seed", 1), ("seed", 2)))
    with pytest.raises(ValueError, match="bool, int, float or string"):
        c.RunConfig(scenario=dsip, out_dir=Path("o"), planner_params=(("seed", [1]),))
    with pytest.raises(ValueError, match="single quote"):
        c.RunConfig(scenario=dsip, out_dir=Path("o"), planner_params=(("profile_checkpoint", "/m/it's.pt"),))
    with pytest.raises(ValueError, match="out_dir cannot contain a single quote"):
        c.RunConfig(scenario=dsip, out_dir=Path("/tmp/it's"))


def test_the_controller_lists_agree_with_the_scenario_generator() -> None:
    from sim_bridge import scenario
    from sim_bridge.signals.learned.baselines import BASELINES

    assert c.CONTROLLERS == scenario.CONTROLLERS
    assert c.SIGNAL_CONTROLLERS == scenario.SIGNAL_CONTROLLERS
    assert set(c.LEARNED_CONTROLLERS) == set(BASELINES) <= set(scenario.RUNTIME_SIGNALS)


def test_a_delayed_plan_link_gives_the_planner_a_lead_that_covers_the_delay() -> None:
    from dsip_ros.faults import parse_faults

    assert c.fault_lead_steps(()) == 0
    assert c.fault_lead_steps(parse_faults(["plan@executor:drop=0.3", "kill-planner@60"], 0)) == 0
    assert c.fault_lead_steps(parse_faults(["plan@executor:delay=300~100"], 0)) == 4     # 400 ms
    assert c.fault_lead_steps(parse_faults(["plan@executor:delay=100~50"], 0)) == 2      # 150 ms
    assert c.fault_lead_steps(parse_faults(["plan@executor:delay=3000"], 0)) == c.MAX_LEAD_STEPS
    dsip = c.ScenarioChoice(controller="dsip")
    delayed = parse_faults(["plan@executor:delay=300~100"], 0)
    assert c.RunConfig(scenario=dsip, out_dir=Path("o"), faults=delayed).planner_param_values() == {
        "lead_steps": 4}
    mine = c.RunConfig(scenario=dsip, out_dir=Path("o"), faults=delayed, planner_params=(("lead_steps", 0),))
    assert mine.planner_param_values() == {"lead_steps": 0}                # what the user sets wins
    long = parse_faults(["plan@executor:delay=700"], 0)
    rt = c.RunConfig(scenario=dsip, out_dir=Path("o"), sync="realtime", faults=long)
    assert rt.planner_param_values()["lead_steps"] == 7
