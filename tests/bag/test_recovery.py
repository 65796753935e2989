"""A bag whose writer died keeps its complete chunks; recover() turns it into a valid bag."""

from __future__ import annotations

from pathlib import Path

import pytest
from rosbags.rosbag2 import Reader as RosbagsReader

from dsip_ros.bag.errors import BagNotFoundError, BagTruncatedError
from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.qos_yaml import QosData
from dsip_ros.bag.reader import BagReader
from dsip_ros.bag.recovery import recover
from dsip_ros.bag.writer import BagWriter, WriterConfig
from tests.bag.util import T0_NS, string_cdr


def _killed_bag(path: Path, n: int, flush_at: int) -> list[bytes]:
    """Write ``n`` messages, flush after ``flush_at`` of them, then abandon the writer (no close)."""
    writer = BagWriter(path, WriterConfig(chunk_size_bytes=1024), custom_data={"seed": "11"}).open()
    writer.add_topic(TopicInfo("/chat", "std_msgs/msg/String", (QosData(durability="transient_local"),)))
    payloads = [string_cdr(f"payload number {i} " * 3) for i in range(n)]
    for i, data in enumerate(payloads):
        writer.write("/chat", data, T0_NS + i * 10_000_000)
        if i + 1 == flush_at:
            writer.flush()
    return payloads


def test_recover_keeps_every_complete_chunk(tmp_path: Path) -> None:
    bag = tmp_path / "killed"
    payloads = _killed_bag(bag, 300, flush_at=300)  # everything flushed: nothing may be lost
    with pytest.raises(BagTruncatedError):
        BagReader(bag).open()
    report = recover(bag)
    assert report.recovered_any and report.files[0].kept_original == "killed_0.mcap.truncated"
    with BagReader(bag) as r:
        assert [m.data for m in r.messages()] == payloads
        assert r.metadata.custom == {"seed": "11"}
        stats = r.metadata.topic("/chat")
        assert stats.message_count == 300 and stats.topic.offered_qos[0].durability == "transient_local"
    with RosbagsReader(bag) as rr:
        assert sum(1 for _ in rr.messages()) == 300


def test_recover_loses_only_the_unfinished_chunk(tmp_path: Path) -> None:
    bag = tmp_path / "killed"
    payloads = _killed_bag(bag, 200, flush_at=120)
    recover(bag)
    with BagReader(bag) as r:
        got = [m.data for m in r.messages()]
    # a prefix survives: at least what was flushed, never anything out of order
    assert 120 <= len(got) <= 200 and got == payloads[: len(got)]


def test_recover_leaves_complete_bags_alone(tmp_path: Path) -> None:
    bag = tmp_path / "fine"
    with BagWriter(bag) as w:
        w.add_topic(TopicInfo("/chat", "std_msgs/msg/String"))
        w.write("/chat", string_cdr("x"), T0_NS)
    before = (bag / "fine_0.mcap").read_bytes()
    report = recover(bag)
    assert not report.recovered_any and (bag / "fine_0.mcap").read_bytes() == before
    assert report.metadata.message_count == 1


def test_recover_errors(tmp_path: Path) -> None:
    with pytest.raises(BagNotFoundError):
        recover(tmp_path / "none")
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagNotFoundError, match=r"no \.mcap"):
        recover(tmp_path / "empty")
