"""Small helpers shared by the bag tests: write synthetic bags with BagWriter."""

from __future__ import annotations

import sys
from pathlib import Path

from rclpy.serialization import serialize_message
from std_msgs.msg import String

from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.qos_yaml import QosData
from dsip_ros.bag.writer import BagWriter, WriterConfig

T0_NS = 1_700_000_000_000_000_000


def string_cdr(text: str) -> bytes:
    return serialize_message(String(data=text))


def write_string_bag(path: Path, n: int, period_s: float, topic: str = "/chat",
                     config: WriterConfig | None = None, custom: dict[str, str] | None = None,
                     qos: QosData | None = None) -> list[bytes]:
    """A bag of ``n`` std_msgs/String messages ``period_s`` apart; returns the CDR payloads."""
    payloads = [string_cdr(f"message {i}") for i in range(n)]
    with BagWriter(path, config, custom_data=custom) as writer:
        writer.add_topic(TopicInfo(topic, "std_msgs/msg/String", (qos or QosData(),)))
        for i, data in enumerate(payloads):
            log_ns = T0_NS + round(i * period_s * 1e9)
            writer.write(topic, data, log_ns, log_ns - 5)
    return payloads


class LineWaiter:
    """Collects a child's merged stdout in a thread; ``wait_for(text)`` returns once a line has it."""

    def __init__(self, proc) -> None:
        import threading

        self.proc = proc
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._drain, daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        for line in self.proc.stdout:
            with self._cond:
                self.lines.append(line.rstrip())
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_for(self, text: str, timeout_s: float) -> bool:
        import time

        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not any(text in line for line in self.lines):
                left = deadline - time.monotonic()
                if left <= 0 or not self._thread.is_alive():
                    return any(text in line for line in self.lines)
                self._cond.wait(timeout=min(left, 0.2))
            return True

    def join(self, timeout_s: float = 10.0) -> str:
        self._thread.join(timeout=timeout_s)
        return "\n".join(self.lines)


# `python -m dsip_ros.cli` would define a second CliError class in __main__ (not caught there), so
# tests run the CLI the way the `dsip` entry point does
DSIP = [sys.executable, "-c", "import sys; from dsip_ros.cli import main; sys.exit(main())"]
