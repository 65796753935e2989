"""PlannerConfig from ROS parameter values: unknown names and wrong types are errors that name them."""

from __future__ import annotations

import pytest

from planner_node.config import PlannerConfig


def test_given_values_replace_defaults_and_standard_ros_params_are_skipped() -> None:
    cfg = PlannerConfig.from_params({"use_cbs": False, "torch_threads": 2, "cbs_budget_s": 1,
                                     "use_sim_time": True, "start_type_description_service": True,
                                     "qos_overrides./dsip/plan.publisher.depth": 3})
    assert cfg == PlannerConfig(use_cbs=False, torch_threads=2, cbs_budget_s=1.0)
    assert type(cfg.cbs_budget_s) is float          # an integer is taken for a float setting
    assert PlannerConfig.from_params({}) == PlannerConfig()


def test_unknown_names_are_listed_with_close_matches() -> None:
    with pytest.raises(ValueError, match=r"unknown planner parameters torch_thread \(did you mean "
                                         r"torch_threads\?\), use_cb \(did you mean use_cbs"):
        PlannerConfig.from_params({"use_cb": False, "torch_thread": 2})
    with pytest.raises(ValueError, match="unknown planner parameter zzz;"):
        PlannerConfig.from_params({"zzz": 1})


@pytest.mark.parametrize(
    ("name", "value", "kind"),
    [("torch_threads", 2.0, "an integer"), ("use_cbs", 1, "true or false"),
     ("use_cbs", "false", "true or false"), ("window_policy", 3, "a string"),
     ("cbs_budget_s", True, "a number"), ("cbs_budget_s", "fast", "a number")],
)
def test_a_value_of_the_wrong_type_is_refused(name, value, kind) -> None:
    with pytest.raises(ValueError, match=f"planner parameter {name} takes {kind}"):
        PlannerConfig.from_params({name: value})


def test_values_are_then_validated_by_the_config() -> None:
    with pytest.raises(ValueError, match="torch_threads must be >= 1"):
        PlannerConfig.from_params({"torch_threads": 0})
    with pytest.raises(ValueError, match="policy must be one of"):
        PlannerConfig.from_params({"window_policy": "foo"})
