"""Which message type a Zenoh key carries, and its self-describing schema for MCAP."""

from __future__ import annotations

import functools

import zenoh
from google.protobuf import descriptor_pool, message_factory
from google.protobuf.descriptor_pb2 import FileDescriptorSet
from google.protobuf.message import Message
from mcap_protobuf.schema import build_file_descriptor_set

from harvest_core.keys import STREAMS, Stream
from harvest_core.pubsub import ENCODING_PREFIX

_FDS: dict[str, bytes] = {}  # by full message name (a message class is not Hashable to the type checker)


def file_descriptor_set(message_type: type[Message]) -> bytes:
    """The serialized ``FileDescriptorSet`` of ``message_type`` with all its dependencies (MCAP schema data)."""
    name = message_type.DESCRIPTOR.full_name
    if name not in _FDS:
        fds: FileDescriptorSet = build_file_descriptor_set(message_type)
        _FDS[name] = fds.SerializeToString()
    return _FDS[name]


@functools.cache
def _stream_patterns() -> tuple[tuple[zenoh.KeyExpr, Stream], ...]:
    return tuple((zenoh.KeyExpr(s.key(robot="*", camera="*")), s) for s in STREAMS.values())


@functools.cache
def stream_for_topic(topic: str) -> Stream | None:
    """The harvest stream whose key template matches ``topic`` (a concrete key), or None."""
    try:
        key = zenoh.KeyExpr(topic)
    except Exception:  # zenoh raises ZError for a malformed key
        return None
    for pattern, st in _stream_patterns():
        if pattern.includes(key):
            return st
    return None


def message_type_by_name(full_name: str) -> type[Message] | None:
    """A generated message class from the default pool (``harvest.v1.*``, ``foxglove.*``), or None."""
    try:
        descriptor = descriptor_pool.Default().FindMessageTypeByName(full_name)
    except KeyError:
        return None
    return message_factory.GetMessageClass(descriptor)


def message_type_for(topic: str, zenoh_encoding: str | None) -> type[Message] | None:
    """The key's stream type when the key is a harvest stream, else the type its encoding names, else None."""
    st = stream_for_topic(topic)
    if st is not None:
        return st.message
    if zenoh_encoding and zenoh_encoding.startswith(ENCODING_PREFIX):
        return message_type_by_name(zenoh_encoding[len(ENCODING_PREFIX) :])
    return None
