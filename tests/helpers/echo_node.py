"""Child process for the cross-process DDS test: echoes /rt_in/<Type> back on /rt_out/<Type>.

Usage: python echo_node.py pkg/Type [pkg/Type ...]; prints READY once subscribed.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

sys.path.insert(0, __file__.rsplit("/", 3)[0])
from tests.helpers.messages import message_class

QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def topic_of(type_name: str) -> str:
    return type_name.replace("/", "_")


class Echo(Node):
    def __init__(self, types: list[str]) -> None:
        super().__init__("dsip_test_echo")
        self._pubs = {}
        for type_name in types:
            cls = message_class(type_name)
            pub = self.create_publisher(cls, f"/rt_out/{topic_of(type_name)}", QOS)
            self.create_subscription(cls, f"/rt_in/{topic_of(type_name)}", pub.publish, QOS)


def main(args: list[str] | None = None) -> None:
    rclpy.init(args=args)
    node = Echo(sys.argv[1:])
    print("READY", flush=True)
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()
