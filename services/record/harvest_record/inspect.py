"""Whole-file checks and repair: decode every message with its embedded schema, recover a truncated file."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import Writer as McapWriter
from mcap_protobuf.decoder import DecoderFactory

from . import __version__
from .constants import LIBRARY, PROFILE
from .errors import CorruptRecordingError, RecordError, RecordingFormatError
from .reader import _DECODE_ERRORS, _records, validate

log = logging.getLogger(__name__)


def decode_all(path: str | Path, allow_truncated: bool = False) -> dict:
    """Decode every protobuf message with mcap-protobuf-support's decoder built from the file's own schemas.

    Complete files go through mcap's indexed reader; truncated ones (with ``allow_truncated``) through the
    record walker. Returns counts per schema and the first failures.
    """
    path = str(path)
    factory = DecoderFactory()
    decoded: Counter[str] = Counter()
    failures: list[str] = []
    n_failed = 0
    if not allow_truncated:
        validate(path)  # a damaged chunk is named with its byte, before mcap's reader meets it
        with open(path, "rb") as f:
            try:
                for schema, channel, _message, _decoded in make_reader(
                    f, decoder_factories=[factory]
                ).iter_decoded_messages():
                    decoded[schema.name if schema else channel.message_encoding] += 1
            except _DECODE_ERRORS as exc:
                raise CorruptRecordingError(path, f"unreadable chunk: {exc}") from exc
        return {"messages": sum(decoded.values()), "failed": 0, "by_schema": dict(decoded), "failures": []}
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    decoders: dict[int, Callable[[bytes], object] | None] = {}
    for rec in _records(path):
        if isinstance(rec, Schema):
            schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message):
            ch = channels.get(rec.channel_id)
            if ch is None:
                raise CorruptRecordingError(path, f"message on undeclared channel {rec.channel_id}")
            schema = schemas.get(ch.schema_id)
            try:
                if rec.channel_id not in decoders:
                    decoders[rec.channel_id] = factory.decoder_for(ch.message_encoding, schema)
                decoder = decoders[rec.channel_id]
                if decoder is None:
                    raise RecordError(f"no decoder for encoding '{ch.message_encoding}'")
                decoder(rec.data)
                decoded[schema.name if schema else ch.message_encoding] += 1
            except Exception as exc:
                n_failed += 1
                if len(failures) < 10:
                    failures.append(f"{ch.topic}: {exc}")
    return {"messages": sum(decoded.values()), "failed": n_failed, "by_schema": dict(decoded), "failures": failures}


def recover(src: str | Path, dst: str | Path, overwrite: bool = False) -> int:
    """Write every message of the complete records of ``src`` (e.g. a killed recording) to a complete ``dst``."""
    src, dst = str(src), Path(dst)
    if dst.exists() and not overwrite:
        raise RecordError(f"{dst} exists (use --force to overwrite)")
    if dst.resolve() == Path(src).resolve():
        raise RecordError("output must differ from the input")
    try:
        return _recover(src, dst)
    except RecordingFormatError:
        dst.unlink(missing_ok=True)  # no half-written "recovered" file beside a damaged one
        raise


def _recover(src: str, dst: Path) -> int:
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    n = 0
    with open(dst, "wb") as f:
        w = McapWriter(f)
        w.start(profile=PROFILE, library=f"{LIBRARY}/{__version__} (recovered)")
        for rec in _records(src):
            if isinstance(rec, tuple):
                log.info("%s: %s; recovered up to byte %d", src, rec[2], rec[3])
            elif isinstance(rec, Schema) and rec.id not in schema_ids:
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channel_ids:
                channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0), dict(rec.metadata)
                )
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Message):
                if rec.channel_id not in channel_ids:
                    raise CorruptRecordingError(src, f"message on undeclared channel {rec.channel_id}")
                w.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                n += 1
        w.finish()
    return n
