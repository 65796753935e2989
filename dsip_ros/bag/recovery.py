"""Recover a bag whose recorder was SIGKILLed: keep every complete chunk, rebuild a valid bag. Pure.

For each ``.mcap`` file of the bag that was never finished, the records are streamed until the
first incomplete or damaged one (a chunk is kept whole or not at all, and only when it matches its
CRC); schemas, channels (with their QoS metadata) and the messages of every complete chunk are
rewritten into a finished MCAP file of the same name (the original is kept beside it as
``<name>.mcap.truncated``). ``metadata.yaml`` is then rebuilt from all files, keeping the custom
data of the provisional metadata.yaml the recorder wrote at start.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from dsip_ros.bag import mcapfile
from dsip_ros.bag.errors import BagError, BagNotFoundError, BagTruncatedError
from dsip_ros.bag.metadata import BagMetadata
from dsip_ros.bag.reader import (
    MCAP_MAGIC,
    BagReader,
    _File,
    _mcap_files,
    check_mcap_file,
    metadata_from_files,
)
from dsip_ros.bag.writer import LIBRARY


@dataclass(frozen=True)
class RecoveredFile:
    name: str
    was_truncated: bool
    messages: int           # messages in the (recovered) file
    kept_original: str      # name of the kept truncated original ('' if the file was complete)


@dataclass(frozen=True)
class RecoveryReport:
    bag: Path
    files: tuple[RecoveredFile, ...]
    metadata: BagMetadata

    @property
    def recovered_any(self) -> bool:
        return any(f.was_truncated for f in self.files)


def _salvage(src: Path, dst: Path) -> int:
    """Copy the complete records of an unfinished MCAP ``src`` into a finished ``dst``."""
    schemas: dict[int, int] = {}
    channels: dict[int, int] = {}
    count = 0
    with src.open("rb") as fin, dst.open("xb") as fout:
        writer = Writer(fout, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library=LIBRARY)
        stream = mcapfile.BoundedFile(fin, os.fstat(fin.fileno()).st_size)
        try:
            # each chunk whole or not at all, checked against its CRC: a chunk that was cut or
            # damaged ends the salvage, and no message after it is kept
            for record in mcapfile.records(stream, skip_magic=False, allow_empty_chunks=False):
                if isinstance(record, Schema) and record.id not in schemas:
                    schemas[record.id] = writer.register_schema(record.name, record.encoding, record.data)
                elif isinstance(record, Channel) and record.id not in channels:
                    channels[record.id] = writer.register_channel(
                        record.topic, record.message_encoding, schemas.get(record.schema_id, 0),
                        metadata=dict(record.metadata),
                    )
                elif isinstance(record, Message) and record.channel_id in channels:
                    writer.add_message(channels[record.channel_id], record.log_time, record.data,
                                       record.publish_time, record.sequence)
                    count += 1
                elif isinstance(record, Metadata) and record.name != "rosbag2":
                    writer.add_metadata(record.name, dict(record.metadata))
        except (*mcapfile.DAMAGE, OSError):
            pass  # the first incomplete or damaged record: everything before it is kept
        writer.finish()
    return count


def recover(path: str | Path) -> RecoveryReport:
    """Make the bag at ``path`` (a bag directory, or one .mcap file) valid again."""
    path = Path(path)
    if not path.exists():
        raise BagNotFoundError(f"no bag at {path}")
    files = _mcap_files(path) if path.is_dir() else [path]
    if not files:
        raise BagNotFoundError(f"{path} holds no .mcap files: nothing to recover")
    results = []
    for f in files:
        try:
            check_mcap_file(f)
            results.append(RecoveredFile(f.name, False, -1, ""))
            continue
        except BagTruncatedError:
            pass
        with f.open("rb") as fin:
            if fin.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise BagTruncatedError(
                    f"{f} is cut before the end of its MCAP header: nothing can be recovered; delete it"
                )
        original = f.with_name(f.name + ".truncated")
        if original.exists():
            raise BagError(f"{original} already exists: a previous recovery left it; move it away first")
        os.replace(f, original)
        try:
            n = _salvage(original, f)
        except BaseException:
            if f.exists():
                f.unlink()
            os.replace(original, f)
            raise
        results.append(RecoveredFile(f.name, True, n, original.name))
    custom: tuple[tuple[str, str], ...] = ()
    meta_path = path / "metadata.yaml" if path.is_dir() else None
    if meta_path is not None and meta_path.is_file():
        try:
            custom = BagMetadata.from_yaml(meta_path.read_bytes()).custom_data
        except BagError:
            custom = ()
    if meta_path is None:
        with BagReader(path) as reader:
            metadata = reader.metadata
    else:
        # rebuild from the MCAP files alone (the provisional metadata.yaml has stale counts)
        opened = [_File(f) for f in files]
        try:
            metadata = metadata_from_files(opened, custom_data=custom)
        finally:
            for f in opened:
                f.close()
        tmp = meta_path.with_suffix(".yaml.tmp")
        tmp.write_text(metadata.to_yaml(), encoding="utf-8")
        os.replace(tmp, meta_path)
    counts = {fi.path: fi.message_count for fi in metadata.files}
    results = [
        RecoveredFile(r.name, r.was_truncated, counts.get(r.name, r.messages), r.kept_original)
        for r in results
    ]
    return RecoveryReport(bag=path, files=tuple(results), metadata=metadata)
