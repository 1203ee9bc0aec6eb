"""The malformed payload kinds the loopback attack run sent to every subscribed key (29), built for any
message type, plus the crafted bombs (masks, PNG frames). Deterministic (seeded): a failure reproduces."""

from __future__ import annotations

import json
import random
import struct
import zlib
from collections.abc import Callable

from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

from harvest.v1 import camera_pb2, health_pb2, perception_pb2

F = FieldDescriptor


def _fill(msg: Message, scalar: Callable[[FieldDescriptor], object | None], repeat: int = 1, depth: int = 0) -> Message:
    """Set every field of ``msg`` (recursively, 3 levels) to what ``scalar`` gives for its type."""
    for field in msg.DESCRIPTOR.fields:
        if field.type == F.TYPE_MESSAGE:
            if depth >= 3 or field.message_type.GetOptions().map_entry:
                continue
            if field.is_repeated:
                for _ in range(min(repeat, 4)):
                    _fill(getattr(msg, field.name).add(), scalar, repeat, depth + 1)
            else:
                _fill(getattr(msg, field.name), scalar, repeat, depth + 1)
            continue
        value = scalar(field)
        if value is None:
            continue
        if field.enum_type is not None and not isinstance(value, int):
            continue
        try:
            if field.is_repeated:
                getattr(msg, field.name).extend([value] * repeat)
            else:
                setattr(msg, field.name, value)
        except (TypeError, ValueError):
            pass
    return msg


FLOATS = (F.TYPE_DOUBLE, F.TYPE_FLOAT)
UNSIGNED = (F.TYPE_UINT64, F.TYPE_FIXED64)
SIGNED = (F.TYPE_INT64, F.TYPE_SINT64, F.TYPE_SFIXED64)


def _extreme(kind: str) -> Callable[[FieldDescriptor], object | None]:
    def value(f: FieldDescriptor) -> object | None:
        if f.type in FLOATS:
            return {"nan": float("nan"), "inf": float("inf"), "max": 1e308, "neg": -1e308}.get(kind, None)
        if f.type in UNSIGNED:
            return (1 << 64) - 1 if kind == "max" else None
        if f.type in (F.TYPE_UINT32, F.TYPE_FIXED32):
            return (1 << 32) - 1 if kind == "max" else None
        if f.type in SIGNED:
            return -(1 << 63) if kind == "neg" else ((1 << 63) - 1 if kind == "max" else None)
        if f.type in (F.TYPE_INT32, F.TYPE_SINT32, F.TYPE_SFIXED32, F.TYPE_ENUM):
            return -(1 << 31) if kind == "neg" else ((1 << 31) - 1 if kind == "max" else None)
        if f.type == F.TYPE_STRING:
            return "x" * 65536 if kind == "long" else None
        if f.type == F.TYPE_BYTES:
            return b"\xff" * 65536 if kind == "long" else None
        if f.type == F.TYPE_BOOL:
            return True
        return None

    return value


def payload_kinds(message_type: type[Message], robot: str) -> dict[str, tuple[bytes, bool]]:
    """name -> (payload, sent with the stream's own encoding). 29 kinds."""
    rng = random.Random(15)
    valid = _fill(message_type(), lambda f: 1.0 if f.type in FLOATS else None)
    if "header" in message_type.DESCRIPTOR.fields_by_name:
        valid.header.robot_id = robot  # type: ignore[attr-defined]
    good = valid.SerializeToString() or b"\x0a\x00"
    other = health_pb2.Health(service="evil", detail="not this stream's type")
    other.header.robot_id = robot
    future = message_type()
    if "header" in message_type.DESCRIPTOR.fields_by_name:
        future.header.robot_id, future.header.stamp_ns = robot, 1 << 63  # type: ignore[attr-defined]
    huge_repeat = _fill(message_type(), lambda f: 0.5 if f.type in FLOATS else None, repeat=100_000)
    kinds: dict[str, tuple[bytes, bool]] = {
        "empty": (b"", True),
        "zero_byte": (b"\x00", True),
        "ff16": (b"\xff" * 16, True),
        "random_64": (rng.randbytes(64), True),
        "random_64k": (rng.randbytes(65536), True),
        "random_1m": (rng.randbytes(1 << 20), True),
        "truncated": (good[: max(1, len(good) // 2)], True),
        "trailing_garbage": (good + b"\xff\xff\xff", True),
        "other_type": (other.SerializeToString(), True),
        "wrong_wire_type": (b"\x0d\x00\x00\x80\x7f", True),
        "unterminated_varint": (b"\x08" + b"\xff" * 10, True),
        "length_2g": (b"\x0a\x80\x80\x80\x80\x08", True),
        "nested_groups": (b"\x0b" * 20000, True),
        "field_zero": (b"\x00\x01", True),
        "field_max": (b"\xf8\xff\xff\xff\x0f\x01", True),
        "negative_length": (b"\x0a" + b"\xff" * 9 + b"\x01", True),
        "invalid_utf8": (b"\x0a\x04\x22\x02\xc3\x28", True),  # header.robot_id = invalid UTF-8
        "all_nan": (_fill(message_type(), _extreme("nan")).SerializeToString(), True),
        "all_inf": (_fill(message_type(), _extreme("inf")).SerializeToString(), True),
        "all_max": (_fill(message_type(), _extreme("max")).SerializeToString(), True),
        "all_negative": (_fill(message_type(), _extreme("neg")).SerializeToString(), True),
        "future_stamp": (future.SerializeToString() or b"\x0a\x00", True),
        "long_strings": (_fill(message_type(), _extreme("long")).SerializeToString(), True),
        "huge_repeated": (huge_repeat.SerializeToString(), True),
        "unknown_fields_only": (b"\xc0\x3e\x01", True),  # field 1000 = 1
        "foreign_encoding": (good, False),  # valid bytes, another schema's encoding
        "no_encoding": (good, False),
        "json_text": (json.dumps({"type": "ESTOP", "width_m": 0}).encode(), True),
        "zeros_4k": (b"\x00" * 4096, True),
    }
    assert len(kinds) == 29
    return kinds


def mask_bombs(robot: str, stamp_ns: int) -> perception_pb2.InstanceMasks:
    """Two instances: the 68-byte RLE mask declaring 262144 x 262144 (it crashed the localiser) and the 4-byte
    one declaring 32768 x 32768 (it allocated 1 GiB)."""
    msg = perception_pb2.InstanceMasks(image_width=640, image_height=480)
    msg.header.robot_id, msg.header.stamp_ns = robot, stamp_ns
    for i, (w, data) in enumerate(((262144, struct.pack("<16I", *([0, 0] * 8))), (32768, b"\0\0\0\0"))):
        inst = msg.instances.add(instance_id=i, score=0.99)
        inst.amodal_mask.codec = perception_pb2.MASK_CODEC_RLE
        inst.amodal_mask.width = inst.amodal_mask.height = w
        inst.amodal_mask.data = data
    return msg


def png_bomb(width: int, height: int) -> bytes:
    """A real PNG of ``width`` x ``height`` black pixels (highly compressible: ~190 KB for 8000 x 8000)."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    comp = zlib.compressobj(9)
    rows = b"\0" * ((1 + 3 * width) * 100)
    idat = b"".join(comp.compress(rows) for _ in range(height // 100)) + comp.flush()
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def bomb_frame(robot: str, png: bytes) -> camera_pb2.RgbdFrame:
    """A frame whose header says 640 x 480 and whose PNG is much larger."""
    f = camera_pb2.RgbdFrame(height=480, width=640, rgb=png, rgb_encoding=camera_pb2.RGB_ENCODING_PNG)
    f.header.robot_id, f.header.stamp_ns, f.header.seq = robot, 1, 1
    return f
