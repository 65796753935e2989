"""Loopback-only DDS environment for every process dsip-ros starts.

One place decides how our processes talk: Fast DDS over UDPv4 bound to 127.0.0.1 only, no shared
memory transport (so a killed process leaves no ``/dev/shm`` files), unicast discovery through the
initial peer 127.0.0.1, and a ROS domain id of our own (reserved with ``domain_coordinator``) so
that concurrent runs and test sessions never cross-talk. No rclpy import here.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

# Discovery sends participant announcements to the ports of participant ids
# 0..MAX_PARTICIPANTS-1 on 127.0.0.1. Every process of a run is one participant (rclpy has one
# per context); a run has a bridge, a planner, a recorder, executor hosts and tools.
MAX_PARTICIPANTS = 48

LOOPBACK_PROFILE_XML = f"""<?xml version="1.0" encoding="UTF-8" ?>
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>dsip_udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
        <maxInitialPeersRange>{MAX_PARTICIPANTS}</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="dsip_loopback" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>dsip_udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
        <builtin>
          <initialPeersList>
            <locator>
              <udpv4>
                <address>127.0.0.1</address>
              </udpv4>
            </locator>
          </initialPeersList>
        </builtin>
      </rtps>
    </participant>
  </profiles>
</dds>
"""


class DomainUnavailableError(RuntimeError):
    """No free ROS domain id could be reserved."""


@dataclass(frozen=True)
class DdsEnvironment:
    """What a process needs in its environment to join a loopback dsip domain."""

    domain_id: int
    profile_path: Path

    def variables(self) -> dict[str, str]:
        return {
            "ROS_DOMAIN_ID": str(self.domain_id),
            "RMW_IMPLEMENTATION": "rmw_fastrtps_cpp",
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
            "FASTDDS_DEFAULT_PROFILES_FILE": str(self.profile_path),
            "FASTRTPS_DEFAULT_PROFILES_FILE": str(self.profile_path),
            "RMW_FASTRTPS_USE_QOS_FROM_XML": "0",
        }

    def apply(self, env: dict[str, str] | None = None) -> dict[str, str]:
        """Return ``env`` (default: a copy of ``os.environ``) with these variables set."""
        merged = dict(os.environ if env is None else env)
        merged.update(self.variables())
        return merged


def write_profile(directory: Path) -> Path:
    """Write the loopback Fast DDS profile into ``directory`` and return its path."""
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / "fastdds_loopback.xml"
    path.write_text(LOOPBACK_PROFILE_XML)
    return path


@contextlib.contextmanager
def reserved_domain(start: int = 1, end: int = 100) -> Iterator[int]:
    """Reserve a ROS domain id no other dsip run or test session on this machine holds.

    Like ``domain_coordinator``: the reservation is a TCP socket bound on 127.0.0.1 to port
    32768 + id, held for the duration of the ``with`` block.
    """
    if not 0 <= start <= end <= 232:
        raise ValueError(f"domain id range [{start}, {end}] is outside ROS's 0..232")
    for domain_id in range(start, end + 1):
        sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            sock.bind(("127.0.0.1", 32768 + domain_id))
        except OSError:
            sock.close()
            continue
        try:
            yield domain_id
        finally:
            sock.close()
        return
    raise DomainUnavailableError(
        f"every ROS domain id in [{start}, {end}] is held by another run on this machine; "
        "stop some runs or pass an explicit --domain-id"
    )


def clean_shm_leftovers(timeout_s: float = 20.0) -> str:
    """Remove Fast DDS shared-memory files left by killed processes (``fastdds shm clean``).

    Our profile disables the shared-memory transport, but a process started without it (a user's
    tool, say) leaves ``/dev/shm/fastrtps_*`` behind when killed. ``fastdds shm clean`` removes only
    zombie ports and segments, never ones in use. Returns the tool's report ("" when not installed).
    """
    tool = Path(sys.prefix) / "bin" / "fastdds"
    if not tool.exists():
        return ""
    try:
        result = subprocess.run(
            [str(tool), "shm", "clean"], capture_output=True, text=True, timeout=timeout_s, check=False
        )
    except subprocess.TimeoutExpired:
        return "fastdds shm clean timed out"
    return result.stdout.strip()
