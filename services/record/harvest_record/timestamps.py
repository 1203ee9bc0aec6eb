"""Nanosecond stamps as the ``google.protobuf.Timestamp`` every Foxglove message carries."""

from __future__ import annotations

from google.protobuf.timestamp_pb2 import Timestamp


def timestamp(stamp_ns: int) -> Timestamp:
    return Timestamp(seconds=stamp_ns // 1_000_000_000, nanos=stamp_ns % 1_000_000_000)
