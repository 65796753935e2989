"""The node's poll-before-a-planning-step rule (planner_node.node.Prewarm), without ROS."""

import math

import pytest

from planner_node.config import PlannerConfig
from planner_node.node import PlannerStats, Prewarm


def test_polls_from_arming_until_the_planning_states_or_the_limit():
    p = Prewarm(0.15)
    assert p.timeout_s(10.0) is None                  # nothing armed: block
    p.arm(10.0)                                       # the states of the step before a planning step
    assert p.timeout_s(10.05) == 0.0 and p.timeout_s(10.149) == 0.0
    p.disarm(10.08)                                   # the planning step's states came first
    assert p.timeout_s(10.09) is None
    assert p.armed == 1 and p.polled_s == pytest.approx(0.08)
    p.arm(20.0)                                       # no planning states: polling ends at the limit
    assert p.timeout_s(20.1) == 0.0
    assert p.timeout_s(20.2) is None
    assert p.armed == 2 and p.polled_s == pytest.approx(0.08 + 0.15)
    p.disarm(20.3)                                    # a late disarm adds nothing
    assert p.polled_s == pytest.approx(0.23)


def test_zero_never_polls_and_bad_values_are_refused():
    p = Prewarm(0.0)
    p.arm(1.0)
    assert p.timeout_s(1.0) is None and p.armed == 0
    for bad in (-0.1, 1.5, math.nan):
        with pytest.raises(ValueError, match="prewarm_s"):
            Prewarm(bad)
        with pytest.raises(ValueError, match="prewarm_s"):
            PlannerConfig(prewarm_s=bad)


def test_planner_json_reports_the_polling():
    stats = PlannerStats()
    stats.prewarm_polls, stats.prewarm_polled_s = 3, 0.31234
    out = stats.to_json_dict(PlannerConfig())
    assert out["prewarm_s"] == PlannerConfig().prewarm_s
    assert out["prewarm_polls"] == 3 and out["prewarm_polled_s"] == 0.312


def test_planning_steps_that_never_arrived_are_counted():
    """In realtime the planner keeps only the newest states (qos.LATEST_STATES_QOS): a planning
    step replaced by newer states while a query ran is skipped, and counted."""
    stats = PlannerStats()
    for step in (0, 4, 8, 16, 28, 28, 24):       # 12 missing, 20 and 24 missing; a repeat, a stale one
        stats.note_planning_step(step, 4)
    assert stats.skipped_planning_steps == 3
    assert stats.to_json_dict(PlannerConfig(lead_steps=4))["skipped_planning_steps"] == 3
