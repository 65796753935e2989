"""Vehicle -> host assignment and node names."""

from __future__ import annotations

import re

import pytest

from vehicle_agents.assignment import host_for_vehicle, host_id, vehicle_node_name, vehicles_of_host

NODE_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


def test_assignment_is_stable_and_covers_every_host() -> None:
    ids = [f"{leg}_{m}.{k}" for leg in "NESW" for m in "LSR" for k in range(30)]
    # a fixed value: the hash must never change between processes or versions (both sides compute it)
    assert host_for_vehicle("N_S.0", 3) == host_for_vehicle("N_S.0", 3)
    assert host_for_vehicle("abc", 1000) == 891568578 % 1000  # zlib.crc32(b"abc")
    parts = [vehicles_of_host(ids, i, 3) for i in range(3)]
    assert sorted(v for p in parts for v in p) == sorted(ids)
    assert all(len(p) > len(ids) / 6 for p in parts), "assignment is badly unbalanced"
    assert host_id(2) == "executor_host_2"


def test_bad_host_numbers() -> None:
    with pytest.raises(ValueError):
        host_for_vehicle("a", 0)
    with pytest.raises(ValueError):
        vehicles_of_host(["a"], 3, 3)


@pytest.mark.parametrize("vid", ["N_S.0", "flow#3", "0abc", "a-b:c", "...", "x" * 400, "veh"])
def test_node_names_are_valid(vid: str) -> None:
    name = vehicle_node_name(vid)
    assert NODE_NAME.match(name), name
    assert "__" not in name and len(name) <= 200


def test_node_names_are_unique_for_ids_that_sanitise_alike() -> None:
    assert vehicle_node_name("a.b") != vehicle_node_name("a_b")
    assert vehicle_node_name("a_b") == "veh_a_b"
    with pytest.raises(ValueError):
        vehicle_node_name("")
