"""Read ``header.stamp_ns`` straight from protobuf wire bytes, without decoding the message.

Every harvest.v1 message has ``Header header = 1`` with ``uint64 stamp_ns = 1``. The recorder uses the stamp as
MCAP publish time for every message, including 1.5 MB frames, so it walks the wire format instead of parsing
(which would copy the image bytes).
"""

from __future__ import annotations

from google.protobuf.message import Message

_WT_VARINT, _WT_I64, _WT_LEN, _WT_I32 = 0, 1, 2, 5
_HEADER_FULL_NAME = "harvest.v1.Header"


def _varint(buf: bytes | memoryview, pos: int) -> tuple[int, int]:
    result = shift = 0
    while True:
        if pos >= len(buf) or shift > 63:
            raise ValueError("truncated varint")
        b = buf[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7


def _skip(buf: bytes | memoryview, pos: int, wire_type: int) -> int:
    if wire_type == _WT_VARINT:
        return _varint(buf, pos)[1]
    if wire_type == _WT_I64:
        return pos + 8
    if wire_type == _WT_LEN:
        n, pos = _varint(buf, pos)
        return pos + n
    if wire_type == _WT_I32:
        return pos + 4
    raise ValueError(f"unsupported wire type {wire_type}")


def _field(buf: bytes | memoryview, number: int, wire_type: int) -> tuple[int, int] | None:
    """(start, value-or-length) of the last occurrence of field ``number`` (protobuf: last one wins)."""
    pos, found = 0, None
    while pos < len(buf):
        tag, pos = _varint(buf, pos)
        num, wt = tag >> 3, tag & 7
        if num == number and wt == wire_type:
            value, after = _varint(buf, pos)
            found = (after, value)
            pos = after + value if wt == _WT_LEN else after
        else:
            pos = _skip(buf, pos, wt)
    if pos != len(buf):
        raise ValueError("field runs past the end of the message")
    return found


def has_harvest_header(message_type: type[Message] | None) -> bool:
    if message_type is None:
        return False
    f = message_type.DESCRIPTOR.fields_by_number.get(1)
    return f is not None and f.message_type is not None and f.message_type.full_name == _HEADER_FULL_NAME


def header_stamp_ns(payload: bytes) -> int | None:
    """``header.stamp_ns`` of a harvest.v1 message's wire bytes; None when absent, zero or malformed."""
    buf = memoryview(payload)
    try:
        header = _field(buf, 1, _WT_LEN)
        if header is None:
            return None
        start, length = header
        stamp = _field(buf[start : start + length], 1, _WT_VARINT)
    except ValueError:
        return None
    if stamp is None or stamp[1] == 0:
        return None
    return stamp[1]
