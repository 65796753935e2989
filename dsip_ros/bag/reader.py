"""BagReader: read a rosbag2 MCAP bag (a directory with metadata.yaml, or one .mcap file). Pure.

Errors are specific: ``BagNotFoundError`` (nothing there), ``BagTruncatedError`` (an MCAP file
whose writer was killed: run ``dsip bag recover``), ``ForeignFileError`` (not MCAP, or MCAP that
is not a ros2/cdr bag), ``BagFormatError`` (inconsistent metadata, or a damaged MCAP file: its
summary or a chunk fails its CRC, or a record cannot be parsed; see ``mcapfile``). Nothing else
escapes on bad input.
"""

from __future__ import annotations

import heapq
from collections.abc import Collection, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

from mcap.records import Channel, Schema

from dsip_ros.bag import mcapfile, qos_yaml
from dsip_ros.bag.errors import BagFormatError, BagNotFoundError, BagTruncatedError, ForeignFileError
from dsip_ros.bag.metadata import BagMetadata, FileInfo, TopicInfo, TopicStats

MCAP_MAGIC = mcapfile.MAGIC


@dataclass(frozen=True)
class BagMessage:
    topic: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int = 0


def check_mcap_file(path: Path) -> None:
    """Raise ForeignFileError / BagTruncatedError unless ``path`` is a finished MCAP file."""
    size = path.stat().st_size
    with path.open("rb") as f:
        head = f.read(len(MCAP_MAGIC))
        if size >= 2 * len(MCAP_MAGIC):
            f.seek(-len(MCAP_MAGIC), 2)
            tail = f.read(len(MCAP_MAGIC))
        else:
            tail = b""
    if size == 0:
        raise BagTruncatedError(f"{path} is empty (0 bytes): its recorder never wrote to it")
    if head != MCAP_MAGIC[: len(head)]:
        raise ForeignFileError(
            f"{path} is not an MCAP file (it starts with {head[:8]!r}, not the MCAP magic): "
            "dsip-ros reads rosbag2 bags stored as MCAP"
        )
    if len(head) < len(MCAP_MAGIC) or tail != MCAP_MAGIC:
        target = path.parent if path.parent.joinpath("metadata.yaml").exists() else path
        raise BagTruncatedError(
            f"{path} was never finished (no MCAP footer: its recorder was killed or the copy is cut): "
            f"run `dsip bag recover {target}` "
            "to rebuild a valid bag from its complete chunks"
        )


def _mcap_files(directory: Path) -> list[Path]:
    def index(p: Path) -> tuple[int, str]:
        tail = p.stem.rsplit("_", 1)[-1]
        return (int(tail) if tail.isdigit() else 0, p.name)

    return sorted((p for p in directory.glob("*.mcap") if p.is_file()), key=index)


class _File:
    """One open, finished MCAP file of the bag (read through ``mcapfile``: a damaged file raises
    BagFormatError, never a library exception, and no damaged length is allocated)."""

    def __init__(self, path: Path) -> None:
        check_mcap_file(path)
        self.path = path
        self.stream: BinaryIO = path.open("rb")
        self.file = mcapfile.BoundedFile(self.stream, path.stat().st_size)
        try:
            header = mcapfile.read_header(self.file)
            self.summary = mcapfile.read_summary(self.file)
        except mcapfile.DAMAGE as exc:
            self.stream.close()
            raise BagFormatError(f"{path} is a damaged MCAP file ({type(exc).__name__}: {exc})") from exc
        if header.profile != "ros2":
            self.stream.close()
            raise ForeignFileError(
                f"{path} is MCAP but not a ROS 2 bag (profile {header.profile!r}, expected 'ros2')"
            )
        channels = self.summary.channels.values() if self.summary else []
        for channel in channels:
            if channel.message_encoding != "cdr":
                self.stream.close()
                raise ForeignFileError(
                    f"{path}: channel {channel.topic} is encoded as {channel.message_encoding!r}, not cdr: "
                    "not a rosbag2 bag"
                )

    def schema_of(self, channel: Channel) -> Schema | None:
        if self.summary is None or channel.schema_id == 0:
            return None
        return self.summary.schemas.get(channel.schema_id)

    def file_info(self) -> FileInfo:
        stats = self.summary.statistics if self.summary else None
        if stats is None or stats.message_count == 0:
            return FileInfo(self.path.name, 0, 0, 0)
        return FileInfo(self.path.name, stats.message_start_time,
                        stats.message_end_time - stats.message_start_time, stats.message_count)

    def messages(self, topics: Collection[str] | None, start_ns: int | None) -> Iterator[BagMessage]:
        """In log-time order. A damaged chunk raises BagFormatError when it is reached: the
        messages before it (in log-time order) have been yielded, and each was checked whole."""
        try:
            if self.summary is None or not self.summary.chunk_indexes:
                found: Iterable = mcapfile.linear_messages(self.file, topics, start_ns)
            else:
                found = mcapfile.indexed_messages(self.file, self.summary, topics, start_ns)
            for channel, message in found:
                yield BagMessage(channel.topic, message.data, message.log_time, message.publish_time,
                                 message.sequence)
        except mcapfile.DAMAGE as exc:
            raise BagFormatError(f"{self.path}: damaged record ({type(exc).__name__}: {exc})") from exc

    def close(self) -> None:
        self.stream.close()


def metadata_from_files(files: list[_File], custom_data: tuple[tuple[str, str], ...] = ()) -> BagMetadata:
    """The bag's metadata, rebuilt from the MCAP summaries alone."""
    topics: dict[str, TopicInfo] = {}
    counts: dict[str, int] = {}
    for f in files:
        if f.summary is None:
            continue
        stats = f.summary.statistics
        for channel_id, channel in f.summary.channels.items():
            schema = f.schema_of(channel)
            if channel.topic not in topics:
                try:
                    offered = tuple(qos_yaml.load(channel.metadata.get("offered_qos_profiles", "")))
                except ValueError as exc:
                    raise BagFormatError(f"{f.path}: channel {channel.topic}: {exc}") from exc
                type_name = schema.name if schema is not None else channel.metadata.get("type", "")
                if type_name.count("/") == 1:
                    pkg, name = type_name.split("/")
                    type_name = f"{pkg}/msg/{name}"
                try:
                    topics[channel.topic] = TopicInfo(
                        name=channel.topic, type=type_name, offered_qos=offered,
                        type_hash=channel.metadata.get("topic_type_hash", ""),
                    )
                except ValueError as exc:
                    raise BagFormatError(f"{f.path}: channel {channel.topic}: {exc}") from exc
                counts[channel.topic] = 0
            if stats is not None:
                counts[channel.topic] += stats.channel_message_counts.get(channel_id, 0)
    infos = [f.file_info() for f in files]
    with_msgs = [i for i in infos if i.message_count]
    start = min((i.starting_time_ns for i in with_msgs), default=0)
    end = max((i.starting_time_ns + i.duration_ns for i in with_msgs), default=0)
    return BagMetadata(
        files=tuple(infos), topics=tuple(TopicStats(t, counts[n]) for n, t in topics.items()),
        starting_time_ns=start, duration_ns=end - start if with_msgs else 0,
        message_count=sum(i.message_count for i in infos), custom_data=custom_data,
    )


class BagReader:
    """Reads a bag. Context manager; ``close()`` is idempotent."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._files: list[_File] = []
        self._metadata: BagMetadata | None = None
        self._definitions: dict[str, tuple[str, str]] = {}

    def open(self) -> BagReader:
        if self._files:
            return self
        path = self.path
        if not path.exists():
            raise BagNotFoundError(
                f"no bag at {path}: give a bag directory (with metadata.yaml) or an .mcap file"
            )
        yaml_meta: BagMetadata | None = None
        if path.is_dir():
            meta_path = path / "metadata.yaml"
            if meta_path.is_file():
                yaml_meta = BagMetadata.from_yaml(meta_path.read_bytes(), str(meta_path))
                if yaml_meta.storage_identifier != "mcap":
                    raise ForeignFileError(
                        f"{path} is a rosbag2 bag stored as {yaml_meta.storage_identifier!r}; dsip-ros reads "
                        "MCAP bags only (convert it, e.g. with rosbags-convert)"
                    )
                paths = [path / Path(f.path).name for f in yaml_meta.files]
                missing = [str(p) for p in paths if not p.is_file()]
                if missing:
                    raise BagFormatError(f"{meta_path} lists files that are missing: {missing}")
            else:
                paths = _mcap_files(path)
                if not paths:
                    raise BagNotFoundError(
                        f"{path} is a directory with neither metadata.yaml nor .mcap files: not a bag"
                    )
        else:
            paths = [path]
        try:
            for p in paths:
                self._files.append(_File(p))
        except BaseException:
            self.close()
            raise
        built = metadata_from_files(self._files)
        if yaml_meta is None:
            self._metadata = built
        else:
            # metadata.yaml is authoritative for counts and custom data; MCAP channels fill gaps
            known = {s.topic.name for s in yaml_meta.topics}
            extra = tuple(s for s in built.topics if s.topic.name not in known)
            self._metadata = replace(yaml_meta, topics=yaml_meta.topics + extra)
        for f in self._files:
            if f.summary is None:
                continue
            for channel in f.summary.channels.values():
                schema = f.schema_of(channel)
                if schema is not None:
                    self._definitions.setdefault(
                        self.metadata.topic(channel.topic).topic.type,
                        (schema.encoding, schema.data.decode("utf-8", errors="replace")),
                    )
        return self

    def __enter__(self) -> BagReader:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = []

    @property
    def metadata(self) -> BagMetadata:
        if self._metadata is None:
            raise BagFormatError("the bag reader is not open (use `with BagReader(path)`)")
        return self._metadata

    @property
    def topics(self) -> tuple[TopicStats, ...]:
        return self.metadata.topics

    @property
    def file_paths(self) -> tuple[Path, ...]:
        return tuple(f.path for f in self._files)

    def definition(self, type_name: str) -> tuple[str, str]:
        """(encoding, text) of the schema stored for ``type_name`` ('', '' if none)."""
        return self._definitions.get(type_name, ("", ""))

    def messages(
        self, topics: Collection[str] | None = None, start_ns: int | None = None,
    ) -> Iterator[BagMessage]:
        """Messages in log-time order across all files, optionally only ``topics`` and from ``start_ns``."""
        if not self._files:
            raise BagFormatError("the bag reader is not open (use `with BagReader(path)`)")
        wanted = set(topics) if topics is not None else None
        streams = [f.messages(wanted, start_ns) for f in self._files]
        if len(streams) == 1:
            yield from streams[0]
        else:
            yield from heapq.merge(*streams, key=lambda m: m.log_time_ns)
