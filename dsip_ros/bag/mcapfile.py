"""MCAP records read defensively, for the bag reader and recovery. Pure.

The ``mcap`` library parses well-formed files; on a damaged one it raises whatever its parsing
runs into (``struct.error``, ``KeyError``, ``zstandard.ZstdError``, ...) and allocates what the
damaged lengths declare: a read of a declared length allocates that length before reading, and
zstd allocates the content size a frame header declares. Here the library's record classes are
used on a :class:`BoundedFile`, whose reads never ask for more than the bytes left in the file and
whose seeks stay inside it; chunks are decompressed incrementally, never past the size they
declare, and checked against their CRC; the summary section is checked against the footer's CRC
before it is parsed. Every failure is a :class:`McapDamage` (or one of ``DAMAGE``) naming the offset.
"""

from __future__ import annotations

import heapq
import io
import itertools
import struct
import zlib
from collections.abc import Callable, Collection, Iterator
from typing import BinaryIO

import zstandard
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    Footer,
    Header,
    McapRecord,
    Message,
    MetadataIndex,
    Schema,
    Statistics,
)
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.summary import Summary

MAGIC = b"\x89MCAP0\r\n"
# opcode (1) + record length (8) + summary_start (8) + summary_offset_start (8) + summary_crc (4)
FOOTER_RECORD_SIZE = 29
_ZSTD_WRITE_SIZE = 256 * 1024


class McapDamage(ValueError):
    """Bytes of an MCAP file that cannot be what a writer wrote there."""


# what the mcap library and zstandard raise on damaged bytes (UnicodeDecodeError is a ValueError)
DAMAGE: tuple[type[BaseException], ...] = (
    McapError, ValueError, EOFError, struct.error, KeyError, IndexError, OverflowError, zstandard.ZstdError,
)


class BoundedFile:
    """A binary file opened for reading, seen as exactly ``size`` bytes: ``read(n)`` never asks the
    file for more than the bytes left (a damaged length of 2**40 must not allocate 2**40 bytes),
    and a seek outside the file is damage (the library would seek anywhere a damaged offset says)."""

    def __init__(self, f: BinaryIO, size: int) -> None:
        self._f = f
        self.size = size

    def read(self, n: int | None = -1) -> bytes:
        left = max(self.size - self._f.tell(), 0)
        if n is None or n == -1 or n > left:
            n = left
        elif n < 0:   # the library reads "record length - 22" bytes of a message: a record too short
            raise McapDamage(f"a record declares {n} bytes of data")
        return self._f.read(n)

    def seek(self, offset: int, whence: int = io.SEEK_SET) -> int:
        base = {io.SEEK_SET: 0, io.SEEK_CUR: self._f.tell(), io.SEEK_END: self.size}[whence]
        target = base + offset
        if not 0 <= target <= self.size:
            raise McapDamage(f"an offset points outside the file (byte {target} of {self.size})")
        return self._f.seek(target)

    def tell(self) -> int:
        return self._f.tell()


def _decompressed(chunk: Chunk) -> bytes:
    """The chunk's records, decompressed no further than the size the chunk declares."""
    declared = chunk.uncompressed_size
    if chunk.compression == "":
        data = chunk.data
    elif chunk.compression == "zstd":
        out = bytearray()
        # streaming: the output grows with what the frame really holds, never to a declared size
        for piece in zstandard.ZstdDecompressor().read_to_iter(chunk.data, write_size=_ZSTD_WRITE_SIZE):
            out += piece
            if len(out) > declared:
                raise McapDamage(f"a chunk decompresses to more than the {declared} bytes it declares")
        data = bytes(out)
    elif chunk.compression == "lz4":
        try:
            import lz4.frame
        except ImportError as exc:
            raise McapDamage("a chunk is lz4-compressed and lz4 is not installed") from exc
        data = lz4.frame.decompress(chunk.data)
    else:
        raise McapDamage(f"a chunk declares the unknown compression {chunk.compression[:40]!r}")
    if len(data) != declared:
        raise McapDamage(f"a chunk holds {len(data)} bytes of records, it declares {declared}")
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise McapDamage("a chunk does not match its CRC")
    return data


def chunk_records(chunk: Chunk, allow_empty: bool = True) -> list[McapRecord]:
    """Every record of a chunk, all or nothing (raises McapDamage or one of DAMAGE). No writer
    writes a chunk without records (the mcap library skips empty ones), but a header overwritten
    with zeros reads as one (sizes 0, and a CRC of 0 means none was written): ``allow_empty``
    False refuses it."""
    plain = Chunk(compression="", data=_decompressed(chunk), message_start_time=chunk.message_start_time,
                  message_end_time=chunk.message_end_time, uncompressed_crc=0,
                  uncompressed_size=chunk.uncompressed_size)
    found = breakup_chunk(plain, validate_crc=False)
    if not found and not allow_empty:
        raise McapDamage("a chunk holds no records")
    return found


def records(stream: BoundedFile, skip_magic: bool, allow_empty_chunks: bool = True) -> Iterator[McapRecord]:
    """The records from the stream's offset on, chunks broken up (each chunk whole or not at all)."""
    reader = StreamReader(stream, skip_magic=skip_magic, emit_chunks=True,  # type: ignore[arg-type]
                          record_size_limit=stream.size)
    for record in reader.records:
        if isinstance(record, Chunk):
            yield from chunk_records(record, allow_empty_chunks)
        else:
            yield record


def read_header(stream: BoundedFile) -> Header:
    stream.seek(len(MAGIC))
    data = ReadDataStream(stream)  # type: ignore[arg-type]
    opcode = data.read1()
    data.read8()
    if opcode != Opcode.HEADER:
        raise McapDamage(f"the first record is not a header (opcode {opcode:#x})")
    return Header.read(data)


_SUMMARY_RECORDS = {
    Opcode.STATISTICS: Statistics.read, Opcode.SCHEMA: Schema.read, Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read, Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
}


def _summary_records(section: bytes) -> Iterator[McapRecord]:
    """The records of a summary section the library reads (others skipped), each parsed from
    exactly the bytes its length gives, so that no field can read past its record."""
    view = ReadDataStream(io.BytesIO(section))
    while view.count < len(section):
        opcode = view.read1()
        length = view.read8()
        if length > len(section) - view.count:
            raise McapDamage(f"a summary record of {length} bytes runs past the summary section")
        body = view.read(length)
        parse = _SUMMARY_RECORDS.get(opcode)
        if parse is not None:
            yield parse(ReadDataStream(io.BytesIO(body)))


def read_summary(stream: BoundedFile) -> Summary | None:
    """The summary section (None when the file has none), checked against the footer's CRC."""
    footer_at = stream.size - len(MAGIC) - FOOTER_RECORD_SIZE
    stream.seek(footer_at)
    data = ReadDataStream(stream)  # type: ignore[arg-type]
    opcode = data.read1()
    data.read8()
    if opcode != Opcode.FOOTER:
        raise McapDamage(f"no footer record at byte {footer_at} (opcode {opcode:#x})")
    footer = Footer.read(data)
    if footer.summary_start == 0:
        return None
    if not len(MAGIC) < footer.summary_start <= footer_at:
        raise McapDamage(f"the footer puts the summary at byte {footer.summary_start}, outside the file")
    stream.seek(footer.summary_start)
    section = stream.read(footer_at - footer.summary_start)
    if footer.summary_crc:
        # the CRC covers the summary section and the footer up to its summary_offset_start
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, FOOTER_RECORD_SIZE - 9, footer.summary_start,
                                     footer.summary_offset_start), zlib.crc32(section))
        if crc != footer.summary_crc:
            raise McapDamage("the summary section does not match the footer's CRC")
    summary = Summary()
    for record in _summary_records(section):
        if isinstance(record, Statistics):
            summary.statistics = record
        elif isinstance(record, Schema):
            summary.schemas[record.id] = record
        elif isinstance(record, Channel):
            summary.channels[record.id] = record
        elif isinstance(record, ChunkIndex):
            summary.chunk_indexes.append(record)
        elif isinstance(record, AttachmentIndex):
            summary.attachment_indexes.append(record)
        elif isinstance(record, MetadataIndex):
            summary.metadata_indexes.append(record)
    return summary


MessageTuple = tuple[Channel, Message]


def _wanted(topics: Collection[str] | None, start_ns: int | None) -> Callable[[Channel, Message], bool]:
    def keep(channel: Channel, message: Message) -> bool:
        return ((topics is None or channel.topic in topics)
                and (start_ns is None or message.log_time >= start_ns))
    return keep


def indexed_messages(stream: BoundedFile, summary: Summary, topics: Collection[str] | None,
                     start_ns: int | None) -> Iterator[MessageTuple]:
    """The messages of the chunks the summary indexes, in log-time order; ties in file order (as
    the library's SeekingReader orders them). Only the chunks that may hold wanted messages are read."""
    keep = _wanted(topics, start_ns)
    seq = itertools.count()
    # (log time, chunk offset, record index in the chunk (-1: the chunk itself), tie-break, item)
    heap: list[tuple[int, int, int, int, object]] = []
    for index in summary.chunk_indexes:
        if start_ns is not None and index.message_end_time < start_ns:
            continue
        if (topics is not None and index.message_index_offsets
                and not any(summary.channels[c].topic in topics for c in index.message_index_offsets)):
            continue
        heap.append((index.message_start_time, index.chunk_start_offset, -1, next(seq), index))
    heapq.heapify(heap)
    while heap:
        _, offset, position, _, item = heapq.heappop(heap)
        if position >= 0:
            yield item  # type: ignore[misc]
            continue
        stream.seek(offset)
        data = ReadDataStream(stream)  # type: ignore[arg-type]
        opcode = data.read1()
        data.read8()
        if opcode != Opcode.CHUNK:
            raise McapDamage(f"the chunk index points at byte {offset}, where no chunk starts")
        chunk = Chunk.read(data)
        # the index (in the CRC-checked summary) and the chunk's own header must agree on how its
        # records are stored: a header overwritten with zeros would read as an empty chunk
        if ((chunk.compression, len(chunk.data), chunk.uncompressed_size)
                != (item.compression, item.compressed_size, item.uncompressed_size)):  # type: ignore[attr-defined]
            raise McapDamage(f"the chunk at byte {offset} does not match its index")
        for k, record in enumerate(chunk_records(chunk)):
            if isinstance(record, Message):
                channel = summary.channels[record.channel_id]
                if keep(channel, record):
                    heapq.heappush(heap, (record.log_time, offset, k, next(seq), (channel, record)))


def linear_messages(stream: BoundedFile, topics: Collection[str] | None,
                    start_ns: int | None) -> list[MessageTuple]:
    """Every message of a file without chunk indexes, read from the start, in log-time order
    (stable: ties in file order, as the library's NonSeekingReader sorts them)."""
    keep = _wanted(topics, start_ns)
    schemas: set[int] = set()
    channels: dict[int, Channel] = {}
    out: list[MessageTuple] = []
    stream.seek(0)
    for record in records(stream, skip_magic=False):
        if isinstance(record, Schema):
            schemas.add(record.id)
        elif isinstance(record, Channel):
            if record.schema_id != 0 and record.schema_id not in schemas:
                raise McapDamage(f"channel {record.id} names schema {record.schema_id}, not in the file")
            channels[record.id] = record
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                raise McapDamage(f"a message names channel {record.channel_id}, not in the file")
            if keep(channel, record):
                out.append((channel, record))
    out.sort(key=lambda cm: cm[1].log_time)
    return out
