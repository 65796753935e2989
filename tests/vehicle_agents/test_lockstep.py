"""The lockstep protocol core (sim_bridge.lockstep): completion, misses, late and foreign arrays."""

from __future__ import annotations

import pytest

from dsip_ros.types import MODE_SUMO, VehicleCommand
from sim_bridge.lockstep import StepTracker, needs_plan
from vehicle_agents.assignment import host_for_vehicle, host_id

IDS = [f"v{i}" for i in range(20)]


def cmds(step: int, host: int, n_hosts: int, skip: str | None = None) -> list[VehicleCommand]:
    return [
        VehicleCommand(vehicle_id=v, step=step, mode=MODE_SUMO)
        for v in IDS if host_for_vehicle(v, n_hosts) == host and v != skip
    ]


def test_needs_plan_every_fourth_step_for_planner_controllers_only() -> None:
    assert [s for s in range(10) if needs_plan(s, True)] == [0, 4, 8]
    assert not any(needs_plan(s, False) for s in range(10))
    with pytest.raises(ValueError):
        needs_plan(0, True, 0)


def test_step_completes_when_every_host_and_the_plan_arrived() -> None:
    tr = StepTracker(2)
    tr.begin(9, IDS, plan_step=8)
    assert not tr.complete()
    assert tr.on_commands(9, host_id(0), cmds(9, 0, 2))
    assert not tr.complete()
    assert tr.on_commands(9, host_id(1), cmds(9, 1, 2))
    assert not tr.complete(), "the plan is still missing"
    tr.on_plan(8)
    assert tr.complete()
    out = tr.finish(timed_out=False)
    assert out.complete and len(out.commands) == len(IDS) and out.released_vehicles == ()
    assert tr.stats.steps == 1 and tr.stats.plan_misses == 0


def test_missing_host_releases_its_vehicles_and_is_counted() -> None:
    tr = StepTracker(2)
    tr.begin(3, IDS, plan_step=None)
    tr.on_commands(3, host_id(0), cmds(3, 0, 2))
    out = tr.finish(timed_out=True)
    owned1 = sorted(v for v in IDS if host_for_vehicle(v, 2) == 1)
    assert out.missing_hosts == (host_id(1),)
    assert sorted(out.released_vehicles) == owned1
    assert [(h, sorted(v)) for h, v in out.missing_by_host] == [(host_id(1), owned1)]
    assert tr.stats.host_misses[host_id(1)] == 1 and tr.stats.steps_timed_out == 1
    assert tr.stats.vehicles_released_missing_host == len(owned1)


def test_vehicle_left_out_of_an_array_is_released() -> None:
    tr = StepTracker(1)
    tr.begin(0, IDS, plan_step=None)
    tr.on_commands(0, host_id(0), cmds(0, 0, 1, skip="v5"))
    out = tr.finish(timed_out=False)
    assert out.released_vehicles == ("v5",) and tr.stats.vehicles_missing_in_array == 1


def test_late_duplicate_and_unknown_arrays_are_counted_and_dropped() -> None:
    tr = StepTracker(1)
    tr.begin(5, IDS, plan_step=None)
    assert not tr.on_commands(4, host_id(0), [])
    assert not tr.on_commands(5, "someone_else", [])
    assert tr.on_commands(5, host_id(0), cmds(5, 0, 1))
    assert not tr.on_commands(5, host_id(0), [])
    s = tr.stats
    assert (s.late_arrays, s.unknown_host_arrays, s.duplicate_arrays) == (1, 1, 1)


def test_plan_arriving_before_its_step_begins_counts() -> None:
    tr = StepTracker(0)
    tr.on_plan(4)
    tr.begin(5, IDS, plan_step=4)
    assert tr.complete()
    tr.finish(timed_out=False)
    tr.begin(9, IDS, plan_step=8)
    tr.on_plan(4)
    assert tr.stats.late_plans == 1
    out = tr.finish(timed_out=True)
    assert out.plan_missing and tr.stats.plan_misses == 1


def test_finish_before_begin_is_an_error() -> None:
    with pytest.raises(RuntimeError):
        StepTracker(1).finish(timed_out=False)


@pytest.mark.parametrize("frame", ["", "map", "a_longer_frame_id"])
def test_plan_header_is_read_from_cdr_bytes(frame: str) -> None:
    from dsip_msgs.msg import Plan, Trajectory
    from rclpy.serialization import serialize_message

    from sim_bridge.lockstep import plan_header_from_cdr

    msg = Plan(plan_id=77, step=2**40 + 5, trajectories=[Trajectory(vehicle_id="x")])
    msg.header.frame_id = frame
    msg.header.stamp.sec = 12
    data = serialize_message(msg)
    assert plan_header_from_cdr(data) == (77, 2**40 + 5)
    with pytest.raises(ValueError):
        plan_header_from_cdr(data[:20])
    with pytest.raises(ValueError):
        plan_header_from_cdr(b"\x07" * 40)
