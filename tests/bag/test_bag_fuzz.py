"""Damaged bags at the bag reader and ``dsip bag recover`` (``dsip_ros.bag``): small valid bags
written with BagWriter, then an MCAP file cut at a random offset, bit-flipped, given a huge
length, overwritten with zeros or random bytes, or metadata.yaml cut or flipped.

Reading either raises a BagError or returns exactly the recorded messages; a damaged chunk met
while reading raises BagFormatError after only recorded messages, in order. Recovering either
raises a BagError or leaves a bag whose damaged file holds a prefix of its recorded messages (the
other files of a split bag all of theirs), and after a cut every message of the chunks complete
before the cut is kept. Every input returns within the time limit (no hang) and nothing but
BagError escapes."""

from __future__ import annotations

import atexit
import functools
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.records import Chunk, Message

from dsip_ros.bag import mcapfile
from dsip_ros.bag.errors import BagError, BagFormatError
from dsip_ros.bag.metadata import TopicInfo
from dsip_ros.bag.qos_yaml import QosData
from dsip_ros.bag.reader import BagReader
from dsip_ros.bag.recovery import recover
from dsip_ros.bag.writer import BagWriter, WriterConfig
from tests.bag.util import T0_NS, string_cdr
from tests.helpers.fuzz import ci_settings, run_check

Record = tuple[str, bytes, int, int]     # topic, data, log time, publish time


@dataclass(frozen=True)
class Base:
    """One valid bag to damage: its directory, its MCAP files, what it and each file holds."""

    directory: Path
    files: tuple[str, ...]
    messages: tuple[Record, ...]
    per_file: dict[str, tuple[Record, ...]]
    # per MCAP file: (end offset of each chunk, messages in the chunks up to it), in file order
    chunk_ends: dict[str, tuple[tuple[int, int], ...]]


def _write(path: Path, config: WriterConfig) -> None:
    with BagWriter(path, config, custom_data={"seed": "3"}) as w:
        w.add_topic(TopicInfo("/chat", "std_msgs/msg/String", (QosData(durability="transient_local"),)))
        w.add_topic(TopicInfo("/other", "std_msgs/msg/String"))
        for i in range(90):
            topic = "/chat" if i % 3 else "/other"
            log_ns = T0_NS + i * 10_000_000
            w.write(topic, string_cdr(f"message {i} on {topic} " + "x" * (i % 7)), log_ns, log_ns - 5, i)


def _chunk_ends(path: Path) -> tuple[tuple[int, int], ...]:
    with path.open("rb") as f:
        stream = mcapfile.BoundedFile(f, path.stat().st_size)
        summary = mcapfile.read_summary(stream)
        assert summary is not None
        ends, total = [], 0
        for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            stream.seek(index.chunk_start_offset + 9)
            records = mcapfile.chunk_records(Chunk.read(ReadDataStream(stream)))  # type: ignore[arg-type]
            total += sum(isinstance(r, Message) for r in records)
            ends.append((index.chunk_start_offset + index.chunk_length, total))
    return tuple(ends)


@functools.cache
def bases() -> dict[str, Base]:
    root = Path(tempfile.mkdtemp(prefix="dsip-bag-fuzz-"))
    atexit.register(shutil.rmtree, root, True)
    out = {}
    for name, config in (("zstd", WriterConfig(chunk_size_bytes=1024)),
                         ("plain", WriterConfig(chunk_size_bytes=1024, compression="none")),
                         ("split", WriterConfig(chunk_size_bytes=1024, max_bag_size_bytes=3000))):
        path = root / name
        _write(path, config)
        with BagReader(path) as r:
            files = tuple(p.name for p in r.file_paths)
        messages, error = _read(path)
        per_file = {f: tuple(_read(path / f)[0]) for f in files}
        assert error is None and len(messages) == 90 and (len(files) > 1) == (name == "split")
        assert messages == [m for f in files for m in per_file[f]]
        out[name] = Base(path, files, tuple(messages), per_file, {f: _chunk_ends(path / f) for f in files})
    return out


@dataclass(frozen=True)
class Damage:
    base: str
    target: str          # an MCAP file of the bag, or "metadata.yaml"
    how: str             # cut | flip | cut+flip | length | zeros | cut+zeros | random
    cut: int             # where the file ends ("cut"), or where the damage starts
    flips: tuple[tuple[int, int], ...] = ()
    value: int = 0       # "length": the 8-byte value written at ``cut``; "zeros": how many bytes
    zeros_at: int = 0    # "cut+zeros": where the zeros start
    noise: bytes = b""
    single_file: bool = False    # open the damaged .mcap file itself instead of the bag directory


@st.composite
def damages(draw) -> Damage:
    name = draw(st.sampled_from(sorted(bases())))
    base = bases()[name]
    target = draw(st.sampled_from([*base.files, *base.files, "metadata.yaml"]))
    size = (base.directory / target).stat().st_size
    how = draw(st.sampled_from(["cut", "cut", "flip", "cut+flip", "length", "zeros", "cut+zeros", "random"]))
    at = draw(st.integers(0, size - 1))
    flip = st.tuples(st.integers(0, size - 1), st.integers(0, 7))
    flips = tuple(draw(st.lists(flip, min_size=1, max_size=4)))
    value = draw(st.sampled_from([2**64 - 1, 2**63, 2**40, 2**32 - 1, size, size + 1, 0])
                 | st.integers(0, 2**64 - 1)) if how == "length" else draw(st.integers(1, 64))
    noise = draw(st.binary(max_size=200)) if how == "random" else b""
    single = target != "metadata.yaml" and name != "split" and draw(st.booleans())
    zeros_at = draw(st.integers(0, size - 1)) if how == "cut+zeros" else at
    return Damage(name, target, how, at, flips if "flip" in how else (), value, zeros_at, noise, single)


def _apply(damage: Damage, path: Path) -> None:
    data = bytearray(path.read_bytes())
    if damage.how == "random":
        data = bytearray(damage.noise)
        if damage.cut % 2:
            data[:0] = mcapfile.MAGIC
    for pos, bit in damage.flips:
        data[pos] ^= 1 << bit
    if damage.how == "length":
        data[damage.cut:damage.cut + 8] = damage.value.to_bytes(8, "little")
    elif "zeros" in damage.how:
        at = damage.zeros_at
        data[at:at + damage.value] = bytes(min(damage.value, len(data) - at))
    if "cut" in damage.how:
        data = data[:damage.cut]
    path.write_bytes(bytes(data))


def _read(path: Path) -> tuple[list[Record], BagError | None]:
    got: list[Record] = []
    try:
        with BagReader(path) as r:
            for m in r.messages():
                got.append((m.topic, m.data, m.log_time_ns, m.publish_time_ns))
    except BagError as exc:
        return got, exc
    return got, None


def check_bag(damage: Damage) -> list[str]:
    base = bases()[damage.base]
    with tempfile.TemporaryDirectory(prefix="dsip-bag-fuzz-") as tmp:
        bag = Path(tmp) / "bag"
        shutil.copytree(base.directory, bag)
        _apply(damage, bag / damage.target)
        path = bag / damage.target if damage.single_file else bag
        outcomes = []

        got, error = _read(path)
        if error is None:
            assert got == list(base.messages), "a damaged bag read without error gave other messages"
            outcomes.append("read: all messages")
        else:
            # a damaged chunk is found when it is reached: what came before it is recorded data
            assert not got or isinstance(error, BagFormatError), error
            assert got == list(base.messages[:len(got)]), "messages before the damage differ"
            outcomes.append(f"read: {type(error).__name__}" + (" after some messages" if got else ""))

        try:
            recover(path)
        except BagError as exc:
            outcomes.append(f"recover: {type(exc).__name__}")
            return outcomes
        got, error = _read(path)
        if error is not None:
            outcomes.append(f"recover: ok, read: {type(error).__name__}")
            return outcomes
        files = (damage.target,) if damage.single_file else base.files
        if damage.target not in files:             # metadata.yaml: rebuilt from intact files
            assert got == list(base.messages), "recover lost messages of intact files"
            outcomes.append("recover: all messages")
            return outcomes
        k = files.index(damage.target)
        before = [m for f in files[:k] for m in base.per_file[f]]
        after = [m for f in files[k + 1:] for m in base.per_file[f]]
        own = got[len(before):len(got) - len(after)]
        assert got[:len(before)] == before and got[len(got) - len(after):] == after, (
            "recover changed the messages of intact files")
        assert own == list(base.per_file[damage.target][:len(own)]), (
            "the recovered messages of the damaged file are not a prefix of its recorded ones")
        if damage.how == "cut":
            complete = max((n for end, n in base.chunk_ends[damage.target] if end <= damage.cut), default=0)
            assert len(own) >= complete, f"recover kept {len(own)} messages of {complete} in complete chunks"
        whole = len(own) == len(base.per_file[damage.target])
        outcomes.append("recover: all messages" if whole else "recover: a prefix")
    return outcomes


STRATEGY = damages()


@ci_settings(max_examples=150)
@given(STRATEGY)
def test_a_damaged_bag_is_refused_with_a_bag_error_or_its_recorded_messages_kept(damage) -> None:
    run_check(check_bag, damage)


# --- what the fuzzing found (each raised something else, or nothing, before) ------------------

def _bag(tmp_path: Path, compression: str = "zstd") -> tuple[Path, list[Record]]:
    bag = tmp_path / "bag"
    _write(bag, WriterConfig(chunk_size_bytes=1024, compression=compression))
    return bag, _read(bag)[0]


def _chunks(path: Path):
    with path.open("rb") as f:
        summary = mcapfile.read_summary(mcapfile.BoundedFile(f, path.stat().st_size))
    return sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset)


def test_recover_a_file_cut_inside_a_record_header(tmp_path: Path) -> None:
    """A cut 3 bytes into a record's 8-byte length used to raise struct.error out of recover()."""
    bag, messages = _bag(tmp_path)
    mcap = bag / "bag_0.mcap"
    second = _chunks(mcap)[1]
    mcap.write_bytes(mcap.read_bytes()[:second.chunk_start_offset + 4])
    recover(bag)
    got = _read(bag)[0]
    assert 0 < len(got) < len(messages) and got == messages[:len(got)]


def test_a_chunk_declaring_a_huge_size_is_refused_without_allocating_it(tmp_path: Path) -> None:
    """zstd allocates the content size a frame header declares: a damaged header of 2**31 bytes
    used to allocate 2 GiB (ZstdError or MemoryError out of the reader). Now the chunk is
    decompressed as a stream, never past what it holds, and refused."""
    import tracemalloc

    bag, _ = _bag(tmp_path)
    mcap = bag / "bag_0.mcap"
    data = bytearray(mcap.read_bytes())
    # the chunk record: opcode, length, start and end time, uncompressed size, CRC, "zstd", length
    frame = _chunks(mcap)[0].chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 8 + 8
    assert data[frame:frame + 4] == b"\x28\xb5\x2f\xfd"          # the zstd magic
    data[frame + 4:frame + 13] = b"\xe0" + (2**31).to_bytes(8, "little")   # single segment, 8-byte size
    mcap.write_bytes(bytes(data))
    tracemalloc.start()
    try:
        got, error = _read(bag)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert isinstance(error, BagFormatError) and got == [] and peak < 64 * 2**20, (error, peak)


def test_a_flipped_byte_in_a_message_is_found_not_read(tmp_path: Path) -> None:
    """Chunks were not checked against their CRC: a flipped byte inside an uncompressed chunk came
    out as a different message, read (and recovered) without any error."""
    bag, messages = _bag(tmp_path, compression="none")
    mcap = bag / "bag_0.mcap"
    data = bytearray(mcap.read_bytes())
    at = data.index(b"message", _chunks(mcap)[1].chunk_start_offset)
    data[at] ^= 0x20                                          # "message" -> "Message", second chunk
    mcap.write_bytes(bytes(data))
    got, error = _read(bag)
    assert isinstance(error, BagFormatError) and "CRC" in str(error) and got == messages[:len(got)]
    mcap.write_bytes(bytes(data[:-1]))                        # cut as well: recover salvages it
    recover(bag)
    got = _read(bag)[0]
    assert 0 < len(got) < len(messages) and got == messages[:len(got)]   # nothing of the flipped chunk


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_a_length_beyond_the_file_reads_no_further_than_the_file(tmp_path: Path, compression: str) -> None:
    """A chunk declaring 2**64 - 1 bytes of records: the library asked the file for that many
    (OverflowError out of the reader; a smaller huge length allocates it). Reads are now bounded
    by the bytes left in the file; the chunk is then refused, or, where the bytes it really holds
    still decompress to its declared size and CRC (zstd ignores what follows its frame), read."""
    bag, messages = _bag(tmp_path, compression)
    mcap = bag / "bag_0.mcap"
    data = bytearray(mcap.read_bytes())
    length = _chunks(mcap)[1].chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 8   # the records' length
    data[length:length + 8] = (2**64 - 1).to_bytes(8, "little")
    mcap.write_bytes(bytes(data))
    got, error = _read(bag)
    assert (error is None and got == messages) or (
        isinstance(error, BagFormatError) and got == messages[:len(got)]), error


@pytest.mark.parametrize("text", [
    b"\x89\xff not utf-8",
    b"rosbag2_bagfile_information:\n  version: 9\n  topics_with_message_count:\n    - topic_metadata: [1]\n",
])
def test_unreadable_metadata_yaml_is_a_bag_format_error(tmp_path: Path, text: bytes) -> None:
    """Bytes that are not UTF-8 raised UnicodeDecodeError, a list where a mapping belongs
    AttributeError, out of BagReader and recover()."""
    bag, messages = _bag(tmp_path)
    (bag / "metadata.yaml").write_bytes(text)
    _, error = _read(bag)
    assert isinstance(error, BagFormatError) and "metadata.yaml" in str(error)
    recover(bag)                                     # rebuilt from the MCAP files
    assert _read(bag) == (messages, None)


def test_a_chunk_header_overwritten_with_zeros_is_found(tmp_path: Path) -> None:
    """Zeros over a chunk's header (sizes of 0: an empty chunk, and a CRC of 0 means "none
    written") read as a chunk without messages: its messages were left out without any error.
    The reader now checks each chunk's header against its index, and recover() refuses an empty
    chunk (no writer writes one)."""
    bag, messages = _bag(tmp_path, compression="none")
    mcap = bag / "bag_0.mcap"
    data = bytearray(mcap.read_bytes())
    second = _chunks(mcap)[1].chunk_start_offset
    # start and end time (8 + 8), uncompressed size (8), CRC (4), compression (4 + 0), records' length (8)
    data[second + 9:second + 49] = bytes(40)
    mcap.write_bytes(bytes(data))
    got, error = _read(bag)
    assert isinstance(error, BagFormatError) and "does not match its index" in str(error), error
    assert got == messages[:len(got)]
    mcap.write_bytes(bytes(data[:-1]))                     # cut as well: recover salvages it
    recover(bag)
    got = _read(bag)[0]
    assert got == messages[:len(got)] and len(got) < len(messages)
