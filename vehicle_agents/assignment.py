"""Which executor host owns which vehicle, and what its node is called. Pure; both sides use it.

The bridge and every executor host compute the same assignment from the vehicle id alone (a stable
CRC-32 of the UTF-8 id, mod the number of hosts), so no assignment messages are needed and a
restarted host takes back exactly its vehicles.
"""

from __future__ import annotations

import re
import zlib
from collections.abc import Iterable

_INVALID = re.compile(r"[^A-Za-z0-9_]")
_REPEATED_UNDERSCORE = re.compile(r"_{2,}")
NODE_PREFIX = "veh_"
MAX_NODE_NAME = 200


def host_for_vehicle(vehicle_id: str, num_hosts: int) -> int:
    """Index of the executor host that owns ``vehicle_id`` (0 <= index < num_hosts)."""
    if num_hosts < 1:
        raise ValueError(f"the number of executor hosts must be >= 1, got {num_hosts}")
    return zlib.crc32(vehicle_id.encode("utf-8")) % num_hosts


def vehicles_of_host(vehicle_ids: Iterable[str], host_index: int, num_hosts: int) -> list[str]:
    if not 0 <= host_index < num_hosts:
        raise ValueError(f"host index {host_index} is outside 0..{num_hosts - 1}")
    return [v for v in vehicle_ids if host_for_vehicle(v, num_hosts) == host_index]


def host_id(host_index: int) -> str:
    """The ``host_id`` an executor host puts in its command arrays (and its node name)."""
    return f"executor_host_{host_index}"


def vehicle_node_name(vehicle_id: str) -> str:
    """A valid ROS node name for a SUMO vehicle id, unique per id.

    ROS node names allow letters, digits and underscores and must not start with a digit; SUMO ids
    often contain '.', '#', '-' or ':'. Ids that need changing get a CRC-32 suffix so that, e.g.,
    "a.b" and "a_b" never share a name.
    """
    if not vehicle_id:
        raise ValueError("a vehicle id must not be empty")
    clean = _REPEATED_UNDERSCORE.sub("_", _INVALID.sub("_", vehicle_id)).strip("_")
    name = NODE_PREFIX + clean
    if clean != vehicle_id:
        name = f"{name.rstrip('_')}_{zlib.crc32(vehicle_id.encode('utf-8')):08x}"
    if len(name) > MAX_NODE_NAME:
        name = f"{NODE_PREFIX}{clean[:MAX_NODE_NAME - 20]}_{zlib.crc32(vehicle_id.encode('utf-8')):08x}"
    return name
