"""MCAP writer for harvest recordings: raw payloads, embedded schemas, bounded chunks, rotation.

``RecordingWriter`` writes the bytes it is given (never re-serialized, so replay is byte-equal), registers a
channel per topic with the message's full ``FileDescriptorSet``, closes a chunk when it reaches
``chunk_bytes`` or when ``flush_interval_s`` has passed (so a SIGKILL loses at most one chunk), and rotates to
a new self-contained file by size or duration. Safe as a context manager; ``close()`` is idempotent.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from google.protobuf.message import Message
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from . import __version__
from .constants import (
    COMPRESSIONS,
    DEFAULT_CHUNK_BYTES,
    DEFAULT_FLUSH_INTERVAL_S,
    LIBRARY,
    PROFILE,
)
from .errors import RecordError
from .foxglove_scene import JsonMessage
from .schemas import file_descriptor_set

log = logging.getLogger(__name__)

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
_MESSAGE_RECORD_OVERHEAD = 31  # opcode, length, channel id, sequence, log and publish time


@dataclass(frozen=True)
class WriterOptions:
    chunk_bytes: int = DEFAULT_CHUNK_BYTES
    compression: str = "zstd"
    flush_interval_s: float = DEFAULT_FLUSH_INTERVAL_S
    split_bytes: int = 0  # rotate when a file reaches this size (0: never)
    split_duration_s: float = 0.0  # rotate when a file spans this much log time (0: never)

    def __post_init__(self) -> None:
        if self.chunk_bytes < 1024:
            raise RecordError(f"chunk_bytes must be >= 1024, got {self.chunk_bytes}")
        if self.compression not in COMPRESSIONS:
            raise RecordError(f"compression '{self.compression}' is not one of {', '.join(COMPRESSIONS)}")
        if self.flush_interval_s <= 0:
            raise RecordError("flush_interval_s must be > 0")
        if self.split_bytes < 0 or self.split_duration_s < 0:
            raise RecordError("split sizes and durations must be >= 0")


@dataclass(frozen=True)
class RawSchema:
    """A schema as stored in a recording (name, schema encoding, data) and its channel's message encoding."""

    name: str
    encoding: str
    data: bytes
    message_encoding: str


@dataclass
class FileStats:
    path: Path
    messages: Counter[str] = field(default_factory=Counter)
    bytes: Counter[str] = field(default_factory=Counter)
    chunks: int = 0


class RecordingWriter:
    """Writes one recording (one file, or a numbered series when rotation is on)."""

    def __init__(
        self,
        path: str | Path,
        options: WriterOptions | None = None,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        clock=time.monotonic,
    ) -> None:
        self.options = options or WriterOptions()
        self._base = Path(path)
        if self._base.suffix != ".mcap":
            raise RecordError(f"output must end in .mcap: {path}")
        self._base.parent.mkdir(parents=True, exist_ok=True)
        self._metadata = {k: dict(v) for k, v in (metadata or {}).items()}
        self._clock = clock
        self.files: list[FileStats] = []
        self._stream: BinaryIO | None = None
        self._mcap: McapWriter | None = None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._pending = 0
        self._last_flush = clock()
        self._first_log_time: int | None = None
        self._closed = False
        self._open_next()

    # ---- files -----------------------------------------------------------------------------------------
    @property
    def rotating(self) -> bool:
        return bool(self.options.split_bytes or self.options.split_duration_s)

    @property
    def path(self) -> Path:
        """The file being written now."""
        return self.files[-1].path

    def _path_for(self, index: int) -> Path:
        if not self.rotating:
            return self._base
        return self._base.with_name(f"{self._base.stem}_{index:04d}{self._base.suffix}")

    def _open_next(self) -> None:
        index = len(self.files)
        path = self._path_for(index)
        self._stream = open(path, "wb")  # noqa: SIM115 - closed in _finish_file
        self._mcap = McapWriter(
            self._stream,
            # Chunks are closed by this class (flush), which also flushes the file; mcap's own limit is the backstop.
            chunk_size=self.options.chunk_bytes,
            compression=_COMPRESSION[self.options.compression],
        )
        self._mcap.start(profile=PROFILE, library=f"{LIBRARY}/{__version__}")
        self._channels.clear()
        self._schemas.clear()
        self._first_log_time = None
        self.files.append(FileStats(path))
        for name, data in self._metadata.items():
            entries = dict(data)
            if name == "harvest.recording" and self.rotating:
                entries["file_index"] = str(index)
            self._mcap.add_metadata(name, entries)
        self._stream.flush()
        log.info("writing %s", path)

    def _finish_file(self) -> None:
        if self._mcap is None or self._stream is None:
            return
        self._mcap.finish()
        self._stream.close()
        self._mcap = None
        self._stream = None

    def _maybe_rotate(self, log_time_ns: int) -> None:
        if not self.rotating or not self.files[-1].messages:
            return
        size = self._stream.tell() + self._pending if self._stream else 0
        too_big = self.options.split_bytes and size >= self.options.split_bytes
        too_long = (
            self.options.split_duration_s
            and self._first_log_time is not None
            and log_time_ns - self._first_log_time >= self.options.split_duration_s * 1e9
        )
        if too_big or too_long:
            self._finish_file()
            self._open_next()

    # ---- channels ----------------------------------------------------------------------------------------
    def _channel(
        self,
        topic: str,
        message_type: type[Message] | None,
        channel_metadata: Mapping[str, str],
        raw_schema: RawSchema | None = None,
    ) -> int:
        channel_id = self._channels.get(topic)
        if channel_id is not None:
            return channel_id
        assert self._mcap is not None
        if raw_schema is not None:  # copied from another recording, byte for byte
            if raw_schema.name not in self._schemas:
                self._schemas[raw_schema.name] = self._mcap.register_schema(
                    name=raw_schema.name, encoding=raw_schema.encoding, data=raw_schema.data
                )
            schema_id, encoding = self._schemas[raw_schema.name], raw_schema.message_encoding
        elif message_type is None:
            # Not a protobuf type we know: kept byte-exact on a schemaless channel.
            schema_id, encoding = 0, channel_metadata.get("zenoh.encoding", "application/octet-stream")
        else:
            name = message_type.DESCRIPTOR.full_name
            if name not in self._schemas:
                self._schemas[name] = self._mcap.register_schema(
                    name=name, encoding=SchemaEncoding.Protobuf, data=file_descriptor_set(message_type)
                )
            schema_id, encoding = self._schemas[name], MessageEncoding.Protobuf
        channel_id = self._mcap.register_channel(
            topic=topic, message_encoding=encoding, schema_id=schema_id, metadata=dict(channel_metadata)
        )
        self._channels[topic] = channel_id
        return channel_id

    # ---- messages ----------------------------------------------------------------------------------------
    def write(
        self,
        topic: str,
        payload: bytes,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        message_type: type[Message] | None = None,
        channel_metadata: Mapping[str, str] | None = None,
        sequence: int = 0,
        raw_schema: RawSchema | None = None,
    ) -> None:
        """Append one message (raw payload bytes). Raises RecordError after close().

        The channel's schema is ``message_type``'s FileDescriptorSet, or ``raw_schema`` when copying from another
        file; with neither the channel has no schema.
        """
        if self._closed:
            raise RecordError(f"{self._base}: write after close")
        self._maybe_rotate(log_time_ns)
        assert self._mcap is not None
        channel_id = self._channel(topic, message_type, channel_metadata or {}, raw_schema)
        self._mcap.add_message(
            channel_id=channel_id,
            log_time=log_time_ns,
            data=payload,
            publish_time=publish_time_ns if publish_time_ns is not None else log_time_ns,
            sequence=sequence & 0xFFFFFFFF,
        )
        if self._first_log_time is None:
            self._first_log_time = log_time_ns
        stats = self.files[-1]
        stats.messages[topic] += 1
        stats.bytes[topic] += len(payload)
        self._pending += len(payload) + _MESSAGE_RECORD_OVERHEAD + len(topic)
        if self._pending >= self.options.chunk_bytes:
            self.flush()

    def write_message(
        self,
        topic: str,
        message: Message,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        channel_metadata: Mapping[str, str] | None = None,
    ) -> None:
        """Serialize and append a protobuf message (derived channels)."""
        self.write(topic, message.SerializeToString(), log_time_ns, publish_time_ns, type(message), channel_metadata)

    def write_json(
        self,
        topic: str,
        message: JsonMessage,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        channel_metadata: Mapping[str, str] | None = None,
    ) -> None:
        """Append a JSON message on a channel whose schema is its JSON schema (derived channels)."""
        schema = RawSchema(message.schema_name, "jsonschema", message.schema_bytes(), "json")
        self.write(topic, message.encode(), log_time_ns, publish_time_ns, None, channel_metadata, raw_schema=schema)

    def write_derived(
        self,
        topic: str,
        message: Message | JsonMessage,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        channel_metadata: Mapping[str, str] | None = None,
    ) -> None:
        """A derived (Foxglove) message, protobuf or JSON."""
        if isinstance(message, JsonMessage):
            self.write_json(topic, message, log_time_ns, publish_time_ns, channel_metadata)
        else:
            self.write_message(topic, message, log_time_ns, publish_time_ns, channel_metadata)

    def flush(self) -> None:
        """Close the chunk in progress and push it to the OS, so a killed process leaves it readable."""
        if self._mcap is None or self._stream is None:
            return
        if self._pending:
            self.files[-1].chunks += 1
        self._mcap.flush()
        self._pending = 0
        self._last_flush = self._clock()

    def maybe_flush(self) -> None:
        """Flush when the oldest unflushed message is older than ``flush_interval_s``."""
        if self._pending and self._clock() - self._last_flush >= self.options.flush_interval_s:
            self.flush()

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add a metadata record to the current file (e.g. the final counts)."""
        if self._mcap is not None:
            self._mcap.add_metadata(name, dict(data))

    # ---- lifecycle ---------------------------------------------------------------------------------------
    @property
    def messages_written(self) -> int:
        return sum(sum(f.messages.values()) for f in self.files)

    def close(self) -> None:
        """Write the summary and footer; idempotent."""
        if self._closed:
            return
        self._closed = True
        self._finish_file()

    def __enter__(self) -> RecordingWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
