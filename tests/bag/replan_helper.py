"""Stand-in planner for the --with-planner test: answers every VehicleStateArray with a String.

Publishes ``step <n> vehicles <k>`` on /replan_test for each states message it receives.
"""

from __future__ import annotations

import rclpy
from dsip_msgs.msg import VehicleStateArray
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from std_msgs.msg import String

from dsip_ros import topics
from dsip_ros.qos import STATES_QOS


class ReplanHelper(Node):
    def __init__(self) -> None:
        super().__init__("dsip_test_replanner")
        self._pub = self.create_publisher(String, "/replan_test", 50)
        self.create_subscription(VehicleStateArray, topics.VEHICLE_STATES, self._on_states, STATES_QOS)

    def _on_states(self, msg: VehicleStateArray) -> None:
        self._pub.publish(String(data=f"step {msg.step} vehicles {len(msg.vehicles)}"))


def main() -> None:
    rclpy.init()
    node = ReplanHelper()
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
