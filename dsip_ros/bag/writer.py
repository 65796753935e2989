"""BagWriter: a rosbag2 bag directory of zstd-chunked MCAP files plus ``metadata.yaml``. Pure.

Layout and records follow rosbag2's MCAP storage (Jazzy): profile ``ros2``; one ``ros2msg`` schema
per type (complete definition, see ``schemas``); one ``cdr`` channel per topic with metadata
``offered_qos_profiles`` (YAML) and ``topic_type_hash``; message log_time and publish_time; a
``rosbag2`` metadata record holding ``serialized_metadata`` (the metadata YAML) in every finished
file. Files are ``<bagname>_<i>.mcap``, split by size and/or duration.

Crash safety: the MCAP stream is written unbuffered, so every chunk the writer finished is in the
file even if the process is SIGKILLed; ``flush()`` finishes the open chunk. A provisional
``metadata.yaml`` (with the custom data) is written at open so that ``recovery`` can restore it.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType

from mcap.writer import CompressionType, Writer

from dsip_ros import __version__
from dsip_ros.bag import qos_yaml, schemas
from dsip_ros.bag.errors import BagError, BagExistsError, SchemaNotFoundError
from dsip_ros.bag.metadata import BagMetadata, FileInfo, TopicInfo, TopicStats

DEFAULT_CHUNK_SIZE_BYTES = 768 * 1024
LIBRARY = f"dsip-ros {__version__} (rosbag2-compatible)"
# (encoding, text) of a type's schema; encoding "" means none is known
DefinitionLookup = Callable[[str], tuple[str, str]]


def installed_definition(type_name: str) -> tuple[str, str]:
    """Schema of an installed type (``ros2msg``), or ("", "") when its .msg is not installed."""
    try:
        return "ros2msg", schemas.message_definition(type_name)
    except (SchemaNotFoundError, ValueError):
        return "", ""


class _UnbufferedFile:
    """What mcap's Writer writes to: every write goes straight to the OS (no Python buffer).

    Deliberately not an ``io.RawIOBase``: mcap would wrap one of those in a BufferedWriter.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0
        self.closed = False

    def write(self, data) -> int:  # type: ignore[override]
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self._fd)


@dataclass(frozen=True)
class WriterConfig:
    max_bag_size_bytes: int = 0        # 0 = no split by size
    max_bag_duration_s: float = 0.0    # 0 = no split by duration
    chunk_size_bytes: int = DEFAULT_CHUNK_SIZE_BYTES
    compression: str = "zstd"          # "zstd" or "none"
    ros_distro: str = "jazzy"

    def __post_init__(self) -> None:
        if self.max_bag_size_bytes < 0:
            raise ValueError(f"max bag size must be >= 0 bytes, got {self.max_bag_size_bytes}")
        if self.max_bag_duration_s < 0:
            raise ValueError(f"max bag duration must be >= 0 s, got {self.max_bag_duration_s}")
        if self.chunk_size_bytes < 1024:
            raise ValueError(f"chunk size must be >= 1024 bytes, got {self.chunk_size_bytes}")
        if self.compression not in ("zstd", "none"):
            raise ValueError(f"compression must be 'zstd' or 'none', got {self.compression!r}")


class _OpenFile:
    """One MCAP file being written."""

    def __init__(self, path: Path, config: WriterConfig) -> None:
        self.path = path
        self.stream = _UnbufferedFile(path)
        self.mcap = Writer(
            self.stream, chunk_size=config.chunk_size_bytes,
            compression=CompressionType.ZSTD if config.compression == "zstd" else CompressionType.NONE,
        )
        self.mcap.start(profile="ros2", library=LIBRARY)
        self.schema_ids: dict[str, int] = {}
        self.channel_ids: dict[str, int] = {}
        self.first_ns: int | None = None
        self.last_ns = 0
        self.count = 0

    def info(self) -> FileInfo:
        start = self.first_ns or 0
        return FileInfo(path=self.path.name, starting_time_ns=start,
                        duration_ns=(self.last_ns - start) if self.count else 0, message_count=self.count)


class BagWriter:
    """Writes one bag directory. Refuses to overwrite. Context manager; ``close()`` is idempotent."""

    def __init__(
        self, path: str | Path, config: WriterConfig | None = None, *,
        custom_data: Mapping[str, str] | None = None,
        definition_lookup: DefinitionLookup = installed_definition,
    ) -> None:
        self.path = Path(path)
        self.config = config or WriterConfig()
        self._custom = tuple((str(k), str(v)) for k, v in (custom_data or {}).items())
        for key, _ in self._custom:
            if not key:
                raise ValueError("custom data keys must not be empty")
        self._lookup = definition_lookup
        self._topics: dict[str, TopicInfo] = {}
        self._definitions: dict[str, tuple[str, str]] = {}
        self._counts: dict[str, int] = {}
        self._files: list[FileInfo] = []
        self._current: _OpenFile | None = None
        self._closed = False
        self._opened = False
        self._metadata: BagMetadata | None = None

    # --- lifecycle ---------------------------------------------------------------------------

    def open(self) -> BagWriter:
        if self._opened:
            return self
        if self.path.exists():
            raise BagExistsError(
                f"{self.path} already exists: bags are never overwritten; choose another output or remove it"
            )
        try:
            self.path.mkdir(parents=True)
        except OSError as exc:
            raise BagError(f"cannot create bag directory {self.path}: {exc}") from exc
        self._opened = True
        self._start_file()
        self._write_metadata_yaml()
        return self

    def __enter__(self) -> BagWriter:
        return self.open()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> BagMetadata:
        """Finish the open file and write metadata.yaml; returns the bag's metadata."""
        if self._closed or not self._opened:
            self._closed = True
            return self._metadata or self.metadata()
        self._closed = True
        self._finish_file()
        self._metadata = self.metadata()
        self._write_metadata_yaml()
        return self._metadata

    @property
    def closed(self) -> bool:
        return self._closed

    # --- topics and messages -----------------------------------------------------------------

    def add_topic(self, topic: TopicInfo, definition: tuple[str, str] | None = None) -> None:
        """Register a topic (idempotent for the same name and type)."""
        self._check_writable()
        known = self._topics.get(topic.name)
        if known is not None:
            if known.type != topic.type:
                raise ValueError(f"topic {topic.name} is already recorded as {known.type}, not {topic.type}")
            return
        if topic.serialization_format != "cdr":
            raise ValueError(
                f"only cdr serialization is supported, {topic.name} has {topic.serialization_format}"
            )
        if topic.type not in self._definitions:
            self._definitions[topic.type] = definition if definition is not None else self._lookup(topic.type)
        if not topic.type_hash:
            with contextlib.suppress(SchemaNotFoundError, ValueError):
                topic = replace(topic, type_hash=schemas.type_hash(topic.type))
        self._topics[topic.name] = topic
        self._counts[topic.name] = 0
        assert self._current is not None
        self._register(self._current, topic)

    def has_topic(self, name: str) -> bool:
        return name in self._topics

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None,
              sequence: int = 0) -> None:
        self._check_writable()
        if topic not in self._topics:
            raise KeyError(f"topic {topic} was not added to the bag (call add_topic first)")
        if log_time_ns < 0:
            raise ValueError(f"log time must be >= 0 ns, got {log_time_ns}")
        current = self._current
        assert current is not None
        if current.count and self._should_split(current, log_time_ns):
            self._split()
            current = self._current
            assert current is not None
        current.mcap.add_message(
            channel_id=current.channel_ids[topic], log_time=int(log_time_ns), data=data,
            publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
            sequence=int(sequence) & 0xFFFFFFFF,
        )
        if current.first_ns is None or log_time_ns < current.first_ns:
            current.first_ns = int(log_time_ns)
        current.last_ns = max(current.last_ns, int(log_time_ns))
        current.count += 1
        self._counts[topic] += 1

    def flush(self) -> None:
        """Finish the open chunk so that everything written so far survives a SIGKILL."""
        if self._current is not None and not self._closed:
            self._current.mcap.flush()

    def metadata(self) -> BagMetadata:
        files = list(self._files)
        if self._current is not None and not self._closed:
            files.append(self._current.info())
        with_msgs = [f for f in files if f.message_count]
        start = min((f.starting_time_ns for f in with_msgs), default=0)
        end = max((f.starting_time_ns + f.duration_ns for f in with_msgs), default=0)
        return BagMetadata(
            files=tuple(files),
            topics=tuple(TopicStats(t, self._counts[name]) for name, t in self._topics.items()),
            starting_time_ns=start, duration_ns=end - start if with_msgs else 0,
            message_count=sum(self._counts.values()), custom_data=self._custom,
            ros_distro=self.config.ros_distro,
        )

    # --- internals ---------------------------------------------------------------------------

    def _check_writable(self) -> None:
        if not self._opened:
            raise BagError("the bag writer is not open (use `with BagWriter(...)` or call open())")
        if self._closed:
            raise BagError(f"the bag {self.path} is closed")

    def _should_split(self, current: _OpenFile, log_time_ns: int) -> bool:
        if self.config.max_bag_size_bytes and current.stream.tell() >= self.config.max_bag_size_bytes:
            return True
        if self.config.max_bag_duration_s and current.first_ns is not None:
            return log_time_ns - current.first_ns >= self.config.max_bag_duration_s * 1e9
        return False

    def _register(self, f: _OpenFile, topic: TopicInfo) -> None:
        if topic.type not in f.schema_ids:
            encoding, text = self._definitions[topic.type]
            f.schema_ids[topic.type] = (
                f.mcap.register_schema(topic.type, encoding, text.encode("utf-8")) if encoding else 0
            )
        f.channel_ids[topic.name] = f.mcap.register_channel(
            topic.name, "cdr", f.schema_ids[topic.type],
            metadata={"offered_qos_profiles": qos_yaml.dump(topic.offered_qos),
                      "topic_type_hash": topic.type_hash},
        )

    def _start_file(self) -> None:
        index = len(self._files)
        path = self.path / f"{self.path.name}_{index}.mcap"
        self._current = _OpenFile(path, self.config)
        for topic in self._topics.values():
            self._register(self._current, topic)

    def _finish_file(self) -> None:
        current = self._current
        if current is None:
            return
        self._current = None
        self._files.append(current.info())
        snapshot = BagMetadata(
            files=tuple(self._files),
            topics=tuple(TopicStats(t, self._counts[n]) for n, t in self._topics.items()),
            starting_time_ns=min((f.starting_time_ns for f in self._files if f.message_count), default=0),
            duration_ns=0, message_count=sum(self._counts.values()), custom_data=self._custom,
            ros_distro=self.config.ros_distro,
        )
        snapshot = replace(snapshot, duration_ns=max(
            (f.starting_time_ns + f.duration_ns for f in self._files if f.message_count),
            default=snapshot.starting_time_ns) - snapshot.starting_time_ns)
        current.mcap.add_metadata("rosbag2", {"serialized_metadata": snapshot.to_yaml()})
        current.mcap.finish()
        current.stream.close()

    def _split(self) -> None:
        self._finish_file()
        self._write_metadata_yaml()
        self._start_file()

    def _write_metadata_yaml(self) -> None:
        meta = self._metadata if self._closed and self._metadata else self.metadata()
        tmp = self.path / "metadata.yaml.tmp"
        tmp.write_text(meta.to_yaml(), encoding="utf-8")
        os.replace(tmp, self.path / "metadata.yaml")
