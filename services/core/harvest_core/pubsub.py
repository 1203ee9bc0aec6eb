"""Typed publish / subscribe over Zenoh for harvest.v1 messages.

A payload that does not decode as the stream's message type, or is empty (which would decode as a default
message), is counted and logged (rate-limited) and the subscriber keeps going; it never raises into Zenoh's
callback thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import zenoh
from google.protobuf.message import DecodeError as ProtoDecodeError
from google.protobuf.message import Message

from .channels import FifoChannel, LatestChannel
from .errors import DecodeError
from .keys import Delivery
from .ratelog import RateLimitedLog
from .stats import StreamCounters

M = TypeVar("M", bound=Message)
log = logging.getLogger(__name__)

ENCODING_PREFIX = "application/protobuf;"


def encoding_for(message_type: type[Message]) -> zenoh.Encoding:
    return zenoh.Encoding.APPLICATION_PROTOBUF.with_schema(message_type.DESCRIPTOR.full_name)


def check_encoding(message_type: type[Message], encoding: str | None) -> None:
    """Raises :class:`DecodeError` unless ``encoding`` (when given) names ``message_type``."""
    expected = ENCODING_PREFIX + message_type.DESCRIPTOR.full_name
    if encoding is not None and encoding != expected:
        raise DecodeError(f"encoding '{encoding}' is not '{expected}'")


def decode(payload: bytes, message_type: type[M], encoding: str | None = None) -> M:
    """Decode ``payload`` as ``message_type``; ``encoding`` (when given) must name that type.

    Raises :class:`DecodeError` saying why.
    """
    check_encoding(message_type, encoding)
    try:
        return message_type.FromString(payload)
    except (ProtoDecodeError, ValueError, RuntimeError) as exc:
        raise DecodeError(f"{len(payload)} bytes do not parse as {message_type.DESCRIPTOR.full_name}: {exc}") from exc


@dataclass
class Received(Generic[M]):
    """A decoded message with the transport facts about it."""

    message: M
    key: str
    size_bytes: int


def decode_sample(
    sample: zenoh.Sample,
    message_type: type[M],
    counters: StreamCounters,
    log_bad: RateLimitedLog,
    decoder: Callable[[bytes], Any] | None = None,
) -> Received[M] | None:
    """The sample decoded, counted received; None (counted malformed, logged) when empty or malformed."""
    counters.on_received()
    payload = sample.payload.to_bytes()
    if not payload:  # decodes as a default message (a GripperCommand to close, ...): never a message
        counters.on_malformed("empty")
        log_bad("dropped empty payload on %s", str(sample.key_expr))
        return None
    try:
        if decoder is None:
            msg = decode(payload, message_type, str(sample.encoding))
        else:
            check_encoding(message_type, str(sample.encoding))
            msg = decoder(payload)
    except DecodeError as exc:
        counters.on_malformed()
        log_bad("dropped malformed payload on %s: %s", str(sample.key_expr), exc)
        return None
    return Received(msg, str(sample.key_expr), len(payload))


class TypedPublisher(Generic[M]):
    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        message_type: type[M],
        delivery: Delivery,
        counters: StreamCounters | None = None,
        realtime: bool = False,
        express: bool = False,
    ) -> None:
        self.key = key
        self.message_type = message_type
        self.counters = counters or StreamCounters(key)
        cc = zenoh.CongestionControl.DROP if delivery is Delivery.LATEST else zenoh.CongestionControl.BLOCK
        prio = zenoh.Priority.DATA if delivery is Delivery.LATEST else zenoh.Priority.INTERACTIVE_HIGH
        if realtime:  # robot state: never queued behind frames
            prio = zenoh.Priority.REAL_TIME
        # express: each put leaves at once, never batched with later ones (the e-stop and its acknowledgement)
        self._pub = session.declare_publisher(
            key, encoding=encoding_for(message_type), congestion_control=cc, priority=prio, express=express
        )

    def put(self, message: M) -> None:
        if not isinstance(message, self.message_type):
            raise TypeError(f"{self.key} carries {self.message_type.__name__}, got {type(message).__name__}")
        self.put_bytes(message.SerializeToString())

    def put_bytes(self, payload: bytes | bytearray) -> None:
        """Publish an already-encoded message (replay): receivers cannot tell it from a live one."""
        self._pub.put(payload)
        self.counters.on_published()

    def matching(self) -> bool:
        """Whether a subscriber for this key is known (what a one-shot put needs before it is sent)."""
        status = self._pub.matching_status  # a MatchingStatus at run time (the stubs say bool)
        return bool(getattr(status, "matching", status))

    def close(self) -> None:
        self._pub.undeclare()


class TypedSubscriber(Generic[M]):
    """Decodes into a bounded channel; read with :meth:`recv` (always with a timeout).

    ``decoder`` replaces protobuf's parse of the payload, after the encoding check: for example
    :meth:`harvest_core.frames.RgbdFrameView.parse`, which leaves a frame's pixels in the payload (no copies); it
    raises :class:`DecodeError` on a malformed payload like :func:`decode` does."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        message_type: type[M],
        delivery: Delivery,
        counters: StreamCounters | None = None,
        capacity: int | None = None,
        on_message: Callable[[Received[M]], None] | None = None,
        decoder: Callable[[bytes], Any] | None = None,
    ) -> None:
        self.key = key
        self.message_type = message_type
        self._decoder = decoder
        self.counters = counters or StreamCounters(key)
        self._log_bad = RateLimitedLog()
        self._on_message = on_message
        if delivery is Delivery.LATEST:
            self.channel: LatestChannel | FifoChannel = LatestChannel(capacity or 1, self.counters.on_dropped)
        else:
            self.channel = FifoChannel(capacity or 1024, self.counters.on_dropped)
        self._sub = session.declare_subscriber(key, self._callback)

    def _callback(self, sample: zenoh.Sample) -> None:
        item = decode_sample(sample, self.message_type, self.counters, self._log_bad, self._decoder)
        if item is None:
            return
        if self._on_message is not None:
            try:
                self._on_message(item)
            except Exception:  # a handler bug must not kill Zenoh's callback thread
                self.counters.on_dropped("handler_error")
                log.exception("handler for %s failed", self.key)
            return
        self.channel.put(item)

    def recv(self, timeout: float) -> Received[M] | None:
        return self.channel.get(timeout)

    def close(self) -> None:
        self._sub.undeclare()
        self.channel.close()


class PacedSubscriber(Generic[M]):
    """Receives into a bounded channel inside Zenoh: its receive thread runs no Python and never waits for the
    GIL. A thread of its own decodes each message (as :class:`TypedSubscriber` does, counted) and hands it to
    ``on_message``, at most ``max_rate_hz`` a second (bursts of as many): beyond that the messages wait in the
    channel. A full FIFO channel holds the link back, so a flood is slowed at its source (Zenoh's BLOCK: give the
    subscriber a session of its own, or the link's other streams wait too); ``ring=True`` drops the oldest
    instead, inside Zenoh, uncounted."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        message_type: type[M],
        on_message: Callable[[Received[M]], None],
        counters: StreamCounters | None = None,
        capacity: int = 1024,
        max_rate_hz: float | None = None,
        ring: bool = False,
        name: str = "intake",
    ) -> None:
        self.key = key
        self.message_type = message_type
        self.counters = counters or StreamCounters(key)
        self._on_message = on_message
        self._log_bad = RateLimitedLog()
        self.max_rate_hz = max_rate_hz
        handler: Any = zenoh.handlers.RingChannel(capacity) if ring else zenoh.handlers.FifoChannel(capacity)
        self._sub = session.declare_subscriber(key, handler)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        period = 1.0 / self.max_rate_hz if self.max_rate_hz else 0.0
        burst = max(1.0, self.max_rate_hz or 1.0) * period  # a second's worth of messages at once
        next_s = time.monotonic()
        while True:
            try:
                sample = self._sub.recv()  # blocks in Zenoh, without the GIL
            except Exception:  # undeclared: closing
                return
            item = decode_sample(sample, self.message_type, self.counters, self._log_bad)
            if item is not None:
                try:
                    self._on_message(item)
                except Exception:  # a handler bug must not end the intake
                    self.counters.on_dropped("handler_error")
                    log.exception("handler for %s failed", self.key)
            if period:
                now = time.monotonic()
                next_s = max(next_s + period, now - burst)
                if next_s > now:
                    time.sleep(next_s - now)

    def close(self) -> None:
        self._sub.undeclare()
        self._thread.join(timeout=1.0)
