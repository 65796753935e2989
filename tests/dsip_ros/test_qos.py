import pytest

from dsip_ros import qos


def test_plan_readers_keep_more_than_the_publisher_and_match_it():
    """The planner latches one plan for late joiners; a reader keeps 10, so plans from two
    publishers within one callback are each seen (and a rogue one counted), none overwritten."""
    pub, sub = qos.PLAN_QOS, qos.PLAN_READER_QOS
    assert pub.depth == 1 and sub.depth == 10
    assert (sub.durability, sub.reliability, sub.deadline) == (pub.durability, pub.reliability, pub.deadline)
    assert pub.deadline.nanoseconds == int(qos.PLANNING_PERIOD_S * 1.5 * 1e9)


def test_a_plan_profile_without_room_is_refused():
    with pytest.raises(ValueError, match="depth"):
        qos.plan_qos(depth=0)
