from __future__ import annotations

import socket
import xml.etree.ElementTree as ET

import pytest

from dsip_ros import dds


def test_profile_is_loopback_only_without_shared_memory(tmp_path) -> None:
    path = dds.write_profile(tmp_path)
    root = ET.parse(path).getroot()
    ns = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
    assert [a.text for a in root.iterfind(".//f:interfaceWhiteList/f:address", ns)] == ["127.0.0.1"]
    assert root.find(".//f:useBuiltinTransports", ns).text == "false"
    assert [t.text for t in root.iterfind(".//f:transport_descriptor/f:type", ns)] == ["UDPv4"]
    env = dds.DdsEnvironment(domain_id=7, profile_path=path).variables()
    assert env["ROS_DOMAIN_ID"] == "7" and env["FASTRTPS_DEFAULT_PROFILES_FILE"] == str(path)


def test_reserved_domains_are_distinct_and_released() -> None:
    with dds.reserved_domain(150, 160) as a, dds.reserved_domain(150, 160) as b:
        assert a != b
        probe = socket.socket()
        with pytest.raises(OSError):
            probe.bind(("127.0.0.1", 32768 + a))
        probe.close()
    with dds.reserved_domain(150, 160) as again:
        assert again == a


def test_no_free_domain_raises_with_reason() -> None:
    with dds.reserved_domain(161, 161), pytest.raises(dds.DomainUnavailableError, match="held"), \
            dds.reserved_domain(161, 161):
        pass


def test_bad_domain_range() -> None:
    with pytest.raises(ValueError, match="outside"), dds.reserved_domain(0, 300):
        pass
