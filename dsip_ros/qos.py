"""QoS profiles of every dsip-ros topic, named once and passed to constructors.

The plan topic carries a deadline tied to the planning period (4 steps of 0.1 s = 0.4 s), so a
missed planning cycle is visible to both sides as a requested/offered deadline miss event.
Deadlines are wall-clock, so they are meaningful in realtime mode; in lockstep the bridge's own
timeout makes a miss visible instead. It is transient-local with a history of 1, so a reader that
joins late (a restarted executor host) gets the newest plan at once instead of waiting for the
next; a transient-local writer also serves volatile readers (the live view), while a
transient-local reader matches only transient-local writers, which every plan publisher here is
(the planner, the player of a recorded plan topic, the test helpers).
"""

from __future__ import annotations

from rclpy.duration import Duration
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

PLANNING_PERIOD_S = 0.4

CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

STATES_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

# a planner that plans ahead (realtime, lead_steps > 0) plans from the newest states only: a states
# message that arrives while a query runs is replaced by the next, so the planner never works through
# a backlog of old planning steps whose plans would start in the past (skipped steps are counted)
LATEST_STATES_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

MAP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
)


def plan_qos(planning_period_s: float = PLANNING_PERIOD_S, slack: float = 1.5, depth: int = 1) -> QoSProfile:
    """Plan QoS with a deadline of ``slack`` planning periods; reliable, transient-local, keep last
    ``depth``: 1 for the publisher (a reader that joins late gets the newest plan only), more for a
    reader (plans from two publishers, the planner and a rogue, arriving within one callback are
    each seen and counted, none overwritten unseen; depth is not part of QoS matching)."""
    if planning_period_s <= 0 or slack < 1 or depth < 1:
        raise ValueError(
            f"planning period must be > 0, slack >= 1 and depth >= 1, "
            f"got {planning_period_s}, {slack}, {depth}"
        )
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
        deadline=Duration(nanoseconds=int(planning_period_s * slack * 1e9)),
    )


PLAN_QOS = plan_qos()                 # the planner's publisher
PLAN_READER_QOS = plan_qos(depth=10)  # executor hosts, the bridge

STATUS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=10,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

COMMANDS_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=50,
    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE,
)

# the live view only looks: a best-effort reader costs the publishers no acknowledgements or resends,
# and of the states and plans only the newest sample is ever shown
LIVE_VIEW_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST, depth=1,
    reliability=ReliabilityPolicy.BEST_EFFORT, durability=DurabilityPolicy.VOLATILE,
)
