"""BagWriter/BagReader: layout, metadata, splitting, interop with rosbags and mcap_ros2, bad input."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer
from mcap_ros2.decoder import DecoderFactory
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys import Stores, get_typestore

from dsip_ros.bag.errors import (
    BagExistsError,
    BagFormatError,
    BagNotFoundError,
    BagTruncatedError,
    ForeignFileError,
)
from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.qos_yaml import QosData
from dsip_ros.bag.reader import BagReader
from dsip_ros.bag.writer import BagWriter, WriterConfig
from tests.bag.util import T0_NS, write_string_bag


def test_bag_layout_and_metadata(tmp_path: Path) -> None:
    bag = tmp_path / "run1"
    qos = QosData(depth=1, durability="transient_local")
    payloads = write_string_bag(bag, 20, 0.1, custom={"scenario": "4-MedD", "seed": "7"}, qos=qos)
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run1_0.mcap"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["message_count"] == 20 and info["relative_file_paths"] == ["run1_0.mcap"]
    assert info["duration"]["nanoseconds"] == round(19 * 0.1 * 1e9)
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0_NS
    assert info["custom_data"] == {"scenario": "4-MedD", "seed": "7"}
    topic = info["topics_with_message_count"][0]
    assert topic["message_count"] == 20
    assert topic["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert topic["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    with (bag / "run1_0.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        [channel] = summary.channels.values()
        assert channel.message_encoding == "cdr"
        assert yaml.safe_load(channel.metadata["offered_qos_profiles"])[0]["depth"] == 1
        assert channel.metadata["topic_type_hash"] == topic["topic_metadata"]["type_description_hash"]
        [schema] = summary.schemas.values()
        assert (schema.name, schema.encoding) == ("std_msgs/msg/String", "ros2msg")
        assert all(c.compression == "zstd" for c in summary.chunk_indexes)
        [record] = list(reader.iter_metadata())
        assert record.name == "rosbag2"
        assert yaml.safe_load(record.metadata["serialized_metadata"])["rosbag2_bagfile_information"][
            "message_count"] == 20
    with BagReader(bag) as r:
        got = list(r.messages())
    assert [m.data for m in got] == payloads
    assert got[3].log_time_ns == T0_NS + round(0.3e9) and got[3].publish_time_ns == got[3].log_time_ns - 5


def test_writer_refuses_to_overwrite(tmp_path: Path) -> None:
    (tmp_path / "old").mkdir()
    with pytest.raises(BagExistsError, match="never overwritten"):
        BagWriter(tmp_path / "old").open()


def test_writer_rejects_unknown_topics_and_closed_use(tmp_path: Path) -> None:
    w = BagWriter(tmp_path / "b").open()
    with pytest.raises(KeyError, match="add_topic"):
        w.write("/nope", b"x", 1)
    w.close()
    w.close()  # idempotent
    with pytest.raises(Exception, match="closed"):
        w.add_topic(TopicInfo("/a", "std_msgs/msg/String"))


@pytest.mark.parametrize("config", [WriterConfig(max_bag_size_bytes=3000, chunk_size_bytes=1024),
                                    WriterConfig(max_bag_duration_s=1.0)])
def test_splitting_by_size_and_duration(tmp_path: Path, config: WriterConfig) -> None:
    payloads = write_string_bag(tmp_path / "split", 400, 0.01, config=config)
    files = sorted(p.name for p in (tmp_path / "split").glob("*.mcap"))
    assert len(files) >= 3
    with BagReader(tmp_path / "split") as r:
        assert [f.path for f in r.metadata.files] == [f"split_{i}.mcap" for i in range(len(files))]
        assert sum(f.message_count for f in r.metadata.files) == 400
        assert [m.data for m in r.messages()] == payloads
    if config.max_bag_duration_s:
        with BagReader(tmp_path / "split") as r:
            assert all(f.duration_ns < 1e9 for f in r.metadata.files)
    with RosbagsReader(tmp_path / "split") as rr:
        assert sum(1 for _ in rr.messages()) == 400


def test_rosbags_and_mcap_ros2_decode_our_bag(tmp_path: Path) -> None:
    write_string_bag(tmp_path / "b", 5, 0.1)
    store = get_typestore(Stores.ROS2_JAZZY)
    with RosbagsReader(tmp_path / "b") as rr:
        texts = [store.deserialize_cdr(raw, c.msgtype).data for c, _, raw in rr.messages()]
        assert rr.connections[0].digest.startswith("RIHS01_")
    assert texts == [f"message {i}" for i in range(5)]
    with (tmp_path / "b" / "b_0.mcap").open("rb") as f:
        decoded = [m.data for _, _, _, m in make_reader(f, decoder_factories=[DecoderFactory()])
                   .iter_decoded_messages()]
    assert decoded == texts


def test_reader_reads_a_bag_rosbags_wrote(tmp_path: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    String = store.types["std_msgs/msg/String"]
    with RosbagsWriter(tmp_path / "theirs", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/theirs", "std_msgs/msg/String", typestore=store)
        for i in range(4):
            w.write(conn, T0_NS + i * 1000, store.serialize_cdr(String(data=f"t{i}"), "std_msgs/msg/String"))
    with BagReader(tmp_path / "theirs") as r:
        assert r.metadata.topic("/theirs").message_count == 4
        msgs = list(r.messages())
    assert [m.log_time_ns - T0_NS for m in msgs] == [0, 1000, 2000, 3000]
    assert msgs[0].data == store.serialize_cdr(String(data="t0"), "std_msgs/msg/String")


def test_missing_bag(tmp_path: Path) -> None:
    with pytest.raises(BagNotFoundError, match="no bag at"):
        BagReader(tmp_path / "nothing").open()
    (tmp_path / "empty_dir").mkdir()
    with pytest.raises(BagNotFoundError, match=r"neither metadata\.yaml nor \.mcap"):
        BagReader(tmp_path / "empty_dir").open()


def test_truncated_file(tmp_path: Path) -> None:
    write_string_bag(tmp_path / "b", 50, 0.1)
    f = tmp_path / "b" / "b_0.mcap"
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    with pytest.raises(BagTruncatedError, match="dsip bag recover"):
        BagReader(tmp_path / "b").open()
    with pytest.raises(BagTruncatedError, match="never finished"):
        BagReader(f).open()
    f.write_bytes(b"")
    with pytest.raises(BagTruncatedError, match="empty"):
        BagReader(f).open()


def test_foreign_files(tmp_path: Path) -> None:
    rnd = tmp_path / "random.mcap"
    rnd.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(ForeignFileError, match="not an MCAP file"):
        BagReader(rnd).open()
    json_mcap = tmp_path / "json.mcap"
    with json_mcap.open("wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema("Thing", "jsonschema", b"{}")
        cid = w.register_channel("/thing", "json", sid)
        w.add_message(cid, 1, b"{}", 1)
        w.finish()
    with pytest.raises(ForeignFileError, match="not a ROS 2 bag"):
        BagReader(json_mcap).open()
    sq = tmp_path / "sq"
    sq.mkdir()
    sqlite3.connect(sq / "sq_0.db3").close()
    (sq / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": {
        "version": 5, "storage_identifier": "sqlite3", "relative_file_paths": ["sq_0.db3"],
        "duration": {"nanoseconds": 0}, "starting_time": {"nanoseconds_since_epoch": 0},
        "message_count": 0, "topics_with_message_count": []}}))
    with pytest.raises(ForeignFileError, match="sqlite3"):
        BagReader(sq).open()
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "metadata.yaml").write_text("just: text\n")
    with pytest.raises(BagFormatError, match="rosbag2_bagfile_information"):
        BagReader(bad).open()
