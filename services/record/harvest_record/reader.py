"""Reading harvest recordings back: complete files through mcap's indexed reader, truncated ones record by
record up to the last complete record, and every failure as a :class:`RecordingFormatError` naming the file
and byte offset.

A recorder killed with SIGKILL leaves a file without summary and footer. ``scan`` walks such a file record by
record (a record is complete when its declared length fits in the file), so every complete chunk is
readable; ``iter_messages(..., allow_truncated=True)`` yields their messages in file order.
"""

from __future__ import annotations

import io
import logging
import struct
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.reader import SeekingReader
from mcap.records import Attachment, Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import CRCValidationError, breakup_chunk
from zstandard import ZstdError

from .errors import CorruptRecordingError, NotMcapError, RecordingFormatError, TruncatedRecordingError

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
_RECORD_PREFIX = struct.Struct("<BQ")
MAX_RECORD_BYTES = 4 << 30  # mcap's own default limit; a larger length means a corrupt length field
# What the mcap library and its decompressors raise on damaged bytes: a flipped byte inside a zstd frame fails
# decompression (ZstdError) before the chunk's CRC is compared; lz4 raises RuntimeError; a damaged length inside a
# chunk reads past its end (EOFError, IndexError) or into a huge allocation (MemoryError, OverflowError).
_DECODE_ERRORS = (
    McapError, CRCValidationError, struct.error, zlib.error, UnicodeDecodeError, ValueError, EOFError,
    ZstdError, RuntimeError, KeyError, IndexError, OverflowError, MemoryError,
)  # fmt: skip


@dataclass(frozen=True)
class RawMessage:
    topic: str
    schema_name: str
    message_encoding: str
    channel_metadata: dict[str, str]
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes
    schema_encoding: str = ""
    schema_data: bytes = b""


@dataclass
class ChannelInfo:
    id: int
    topic: str
    schema_name: str
    message_encoding: str
    metadata: dict[str, str]
    messages: int = 0


@dataclass
class RecordingInfo:
    path: str
    size_bytes: int
    complete: bool  # ends with a footer and the closing magic
    profile: str = ""
    library: str = ""
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    schemas: dict[int, str] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[str] = field(default_factory=list)
    messages: int = 0
    chunks: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    readable_bytes: int = 0  # end of the last complete record
    problem: str = ""  # why the file is not complete, when it is not

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9 if self.start_ns is not None and self.end_ns is not None else 0.0

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "size_bytes": self.size_bytes,
            "complete": self.complete,
            "problem": self.problem,
            "profile": self.profile,
            "library": self.library,
            "messages": self.messages,
            "chunks": self.chunks,
            "duration_s": round(self.duration_s, 6),
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "channels": {
                c.topic: {"schema": c.schema_name, "encoding": c.message_encoding, "messages": c.messages}
                for c in sorted(self.channels.values(), key=lambda c: c.topic)
            },
            "metadata": self.metadata,
            "attachments": self.attachments,
        }


# ---- record walking -------------------------------------------------------------------------------------------
def _walk(path: str, f: io.BufferedReader, size: int, read_bodies: bool = True):
    """Yield (offset, opcode, body or None) for each complete record; the last item is ('end', complete, problem)."""
    magic = f.read(len(MAGIC))
    if magic != MAGIC:
        raise NotMcapError(path, f"not an MCAP file (starts with {magic[:8]!r}, expected {MAGIC!r})", 0)
    pos = len(MAGIC)
    while True:
        if pos == size:
            yield ("end", False, f"ends at byte {pos} without a footer")
            return
        prefix = f.read(_RECORD_PREFIX.size)
        if len(prefix) < _RECORD_PREFIX.size:
            yield ("end", False, f"ends at byte {size} inside a record header at byte {pos}")
            return
        opcode, length = _RECORD_PREFIX.unpack(prefix)
        if length > MAX_RECORD_BYTES:
            raise CorruptRecordingError(path, f"record (opcode {opcode:#x}) claims {length} bytes", pos)
        end = pos + _RECORD_PREFIX.size + length
        if end > size:
            yield ("end", False, f"record at byte {pos} (opcode {opcode:#x}) needs {end - size} more bytes")
            return
        if read_bodies or opcode in (Opcode.HEADER, Opcode.FOOTER, Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
            body = f.read(length)
        else:
            f.seek(length, io.SEEK_CUR)
            body = None
        yield (pos, opcode, body)
        pos = end
        if opcode == Opcode.FOOTER:
            tail = f.read(len(MAGIC))
            if tail != MAGIC:
                raise CorruptRecordingError(path, "footer is not followed by the MCAP magic", pos)
            yield ("end", True, "")
            return


def _parse(path: str, offset: int, opcode: int, body: bytes):
    stream = ReadDataStream(io.BytesIO(body))
    try:
        if opcode == Opcode.HEADER:
            return Header.read(stream)
        if opcode == Opcode.SCHEMA:
            return Schema.read(stream)
        if opcode == Opcode.CHANNEL:
            return Channel.read(stream)
        if opcode == Opcode.MESSAGE:
            return Message.read(stream, len(body))
        if opcode == Opcode.METADATA:
            return Metadata.read(stream)
        if opcode == Opcode.ATTACHMENT:
            return Attachment.read(stream)
        if opcode == Opcode.FOOTER:
            return Footer.read(stream)
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(stream)
            if chunk.uncompressed_size > MAX_RECORD_BYTES:
                raise CorruptRecordingError(path, f"chunk claims {chunk.uncompressed_size} uncompressed bytes", offset)
            return breakup_chunk(chunk, validate_crc=True)
    except _DECODE_ERRORS as exc:
        raise CorruptRecordingError(path, f"malformed {Opcode(opcode).name.lower()} record: {exc}", offset) from exc
    return None


def _records(path: str) -> Iterator[object]:
    """Every parsed record in file order (chunks opened), then a final ('end', complete, problem, offset)."""
    p = Path(path)
    if not p.is_file():
        raise RecordingFormatError(path, "no such file")
    size = p.stat().st_size
    with open(p, "rb") as f:
        last_end = len(MAGIC)
        for item in _walk(path, f, size):
            if item[0] == "end":
                yield ("end", item[1], item[2], last_end)
                return
            offset, opcode, body = item
            parsed = _parse(path, offset, opcode, body)
            last_end = offset + _RECORD_PREFIX.size + len(body)
            if isinstance(parsed, list):
                yield from parsed
            elif parsed is not None:
                yield parsed


def scan(path: str | Path) -> RecordingInfo:
    """Walk the whole file (CRC-checking every chunk) and describe it; works on truncated files."""
    path = str(path)
    info = RecordingInfo(path, Path(path).stat().st_size if Path(path).is_file() else 0, complete=False)
    for rec in _records(path):
        if isinstance(rec, tuple):
            _, info.complete, info.problem, info.readable_bytes = rec
        elif isinstance(rec, Header):
            info.profile, info.library = rec.profile, rec.library
        elif isinstance(rec, Schema):
            info.schemas[rec.id] = rec.name
        elif isinstance(rec, Channel):
            if rec.id not in info.channels:
                info.channels[rec.id] = ChannelInfo(
                    rec.id, rec.topic, info.schemas.get(rec.schema_id, ""), rec.message_encoding, dict(rec.metadata)
                )
        elif isinstance(rec, Message):
            ch = info.channels.get(rec.channel_id)
            if ch is None:
                raise CorruptRecordingError(path, f"message on undeclared channel {rec.channel_id}")
            ch.messages += 1
            info.messages += 1
            info.start_ns = rec.log_time if info.start_ns is None else min(info.start_ns, rec.log_time)
            info.end_ns = rec.log_time if info.end_ns is None else max(info.end_ns, rec.log_time)
        elif isinstance(rec, Metadata):
            info.metadata[rec.name] = dict(rec.metadata)
        elif isinstance(rec, Attachment):
            info.attachments.append(rec.name)
    info.chunks = _count_chunks(path)
    return info


def _count_chunks(path: str) -> int:
    size = Path(path).stat().st_size
    with open(path, "rb") as f:
        return sum(
            1 for item in _walk(path, f, size, read_bodies=False) if item[0] != "end" and item[1] == Opcode.CHUNK
        )


def check(path: str | Path) -> None:
    """Raise a clear RecordingFormatError unless ``path`` is a complete MCAP whose index fits the file.

    Cheap: reads the head, the footer and the summary, not the chunks.
    """
    path = str(path)
    p = Path(path)
    if not p.is_file():
        raise RecordingFormatError(path, "no such file")
    size = p.stat().st_size
    with open(p, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise NotMcapError(path, "not an MCAP file (bad magic)", 0)
        f.seek(max(size - len(MAGIC), 0))
        complete = size >= 2 * len(MAGIC) and f.read(len(MAGIC)) == MAGIC
        if not complete:
            chunks, problem = 0, ""
            f.seek(0)
            for item in _walk(path, f, size, read_bodies=False):
                if item[0] == "end":
                    problem = item[2]
                    break
                chunks += item[1] == Opcode.CHUNK
            raise TruncatedRecordingError(
                path,
                f"truncated: {problem} (was the recorder killed?). {chunks} complete chunks are readable: replay "
                "them with --allow-truncated, or rewrite a complete file with `harvest mcap-recover`",
                size,
            )
        f.seek(0)
        try:
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
        except _DECODE_ERRORS as exc:
            raise CorruptRecordingError(path, f"unreadable footer or summary: {exc}") from exc
        if summary is None:
            return
        for ci in summary.chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length > size:
                raise CorruptRecordingError(path, "chunk index points past the end of the file", ci.chunk_start_offset)
        for ch in summary.channels.values():
            if ch.schema_id and ch.schema_id not in summary.schemas:
                raise CorruptRecordingError(path, f"channel {ch.topic} refers to missing schema {ch.schema_id}")


def validate(path: str | Path, allow_truncated: bool = False) -> RecordingInfo:
    """Read the whole file before trusting any of it: the head, footer and summary (``check``), then every record,
    every chunk decompressed and CRC-checked (``scan``). Raises a RecordingFormatError naming the file and byte;
    a truncated file passes only with ``allow_truncated`` (its complete chunks are checked)."""
    try:
        check(path)
    except TruncatedRecordingError:
        if not allow_truncated:
            raise
    return scan(path)


def iter_messages(
    path: str | Path,
    topics: Iterable[str] | None = None,
    start_ns: int | None = None,
    allow_truncated: bool = False,
) -> Iterator[RawMessage]:
    """Messages in log-time order (complete file) or file order (truncated, with ``allow_truncated``).

    Raises TruncatedRecordingError (unless allowed) or CorruptRecordingError before or while yielding.
    """
    path = str(path)
    wanted = set(topics) if topics is not None else None
    try:
        check(path)
        truncated = False
    except TruncatedRecordingError:
        if not allow_truncated:
            raise
        truncated = True
    if truncated:
        yield from _iter_truncated(path, wanted, start_ns)
        return
    with open(path, "rb") as f:
        reader = SeekingReader(f, validate_crcs=True)
        it = reader.iter_messages(topics=sorted(wanted) if wanted is not None else None, starting_at=start_ns)
        while True:
            try:
                schema, channel, msg = next(it)
            except StopIteration:
                return
            except _DECODE_ERRORS as exc:
                raise CorruptRecordingError(path, f"unreadable chunk: {exc}") from exc
            yield RawMessage(
                channel.topic, schema.name if schema else "", channel.message_encoding, dict(channel.metadata),
                msg.log_time, msg.publish_time, msg.sequence, msg.data,
                schema.encoding if schema else "", schema.data if schema else b"",
            )  # fmt: skip


def _iter_truncated(path: str, wanted: set[str] | None, start_ns: int | None) -> Iterator[RawMessage]:
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    for rec in _records(path):
        if isinstance(rec, tuple):
            log.warning("%s: %s; read up to byte %d", path, rec[2], rec[3])
            return
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                raise CorruptRecordingError(path, f"message on undeclared channel {rec.channel_id}")
            sc = schemas.get(ch.schema_id)
            if wanted is not None and ch.topic not in wanted:
                continue
            if start_ns is not None and rec.log_time < start_ns:
                continue
            yield RawMessage(
                ch.topic, sc.name if sc else "", ch.message_encoding, dict(ch.metadata),
                rec.log_time, rec.publish_time, rec.sequence, rec.data,
                sc.encoding if sc else "", sc.data if sc else b"",
            )  # fmt: skip


def time_range(path: str | Path, allow_truncated: bool = False) -> tuple[int, int] | None:
    """(first, last) log time of the recording, from the statistics when complete."""
    path = str(path)
    try:
        check(path)
    except TruncatedRecordingError:
        if not allow_truncated:
            raise
        info = scan(path)
        return (info.start_ns, info.end_ns) if info.start_ns is not None and info.end_ns is not None else None
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    if summary is not None and summary.statistics is not None and summary.statistics.message_count:
        return summary.statistics.message_start_time, summary.statistics.message_end_time
    info = scan(path)
    return (info.start_ns, info.end_ns) if info.start_ns is not None and info.end_ns is not None else None


def channels(path: str | Path, allow_truncated: bool = False) -> list[ChannelInfo]:
    """The channels of a recording (from the summary when complete)."""
    path = str(path)
    try:
        check(path)
    except TruncatedRecordingError:
        if not allow_truncated:
            raise
        return list(scan(path).channels.values())
    with open(path, "rb") as f:
        summary = SeekingReader(f).get_summary()
    if summary is None:
        return list(scan(path).channels.values())
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    return [
        ChannelInfo(
            c.id,
            c.topic,
            summary.schemas[c.schema_id].name if c.schema_id else "",
            c.message_encoding,
            dict(c.metadata),
            counts.get(c.id, 0),
        )  # fmt: skip
        for c in summary.channels.values()
    ]
