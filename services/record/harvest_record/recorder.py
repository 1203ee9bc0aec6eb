"""The recording pipeline: Zenoh subscribers -> bounded raw queue -> writer thread -> MCAP.

The receive callback only timestamps and enqueues the payload bytes (it never decodes), so Zenoh's threads
are never held up by disk or compression. A message is counted ``written`` only once the writer has accepted
it, ``dropped`` (reason ``queue_full``) when the raw queue was full; received = written + dropped + queued.
Foxglove channels are computed on a third thread from a small newest-wins queue per topic (so 100 Hz joint states
never supersede a camera frame): when it falls behind, the skipped derivations are counted (``foxglove_behind``)
and the raw recording is unaffected.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import zenoh
from google.protobuf.message import Message

from harvest_core.channels import KeyedLatestChannel
from harvest_core.stats import StreamCounters

from .constants import (
    CHANNEL_DERIVED_FROM,
    CHANNEL_STREAM,
    CHANNEL_ZENOH_ENCODING,
    DEFAULT_DERIVED_QUEUE,
    DEFAULT_QUEUE_BYTES,
    DEFAULT_QUEUE_MESSAGES,
    DROP_DERIVED_BEHIND,
    DROP_DERIVED_ERROR,
    DROP_QUEUE_FULL,
)
from .foxglove import Derived, DeriverOptions, FoxgloveDeriver
from .schemas import message_type_for, stream_for_topic
from .wire import has_harvest_header, header_stamp_ns

log = logging.getLogger(__name__)

# Drop reasons of derived Foxglove views: a view skipped, no recorded data lost (reported apart from lost data)
DERIVED_DROP_REASONS = frozenset({DROP_DERIVED_BEHIND, DROP_DERIVED_ERROR})
_POLL_S = 0.1
_STOP_TIMEOUT_S = 30.0


@dataclass(slots=True)
class Incoming:
    topic: str
    payload: bytes
    encoding: str
    log_time_ns: int


class RawQueue:
    """FIFO bounded by message count and total payload bytes; refuses (and reports) what does not fit."""

    def __init__(self, max_bytes: int = DEFAULT_QUEUE_BYTES, max_messages: int = DEFAULT_QUEUE_MESSAGES) -> None:
        self.max_bytes, self.max_messages = max_bytes, max_messages
        self._items: deque[Incoming] = deque()
        self._bytes = 0
        self._cond = threading.Condition()
        self.high_water_bytes = 0

    def put(self, item: Incoming) -> bool:
        with self._cond:
            n = len(item.payload)
            if self._items and (len(self._items) >= self.max_messages or self._bytes + n > self.max_bytes):
                return False
            self._items.append(item)
            self._bytes += n
            self.high_water_bytes = max(self.high_water_bytes, self._bytes)
            self._cond.notify()
            return True

    def get_batch(self, timeout: float, max_items: int = 256) -> list[Incoming]:
        with self._cond:
            if not self._items:
                self._cond.wait(timeout)
            batch: list[Incoming] = []
            while self._items and len(batch) < max_items:
                item = self._items.popleft()
                self._bytes -= len(item.payload)
                batch.append(item)
            return batch

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


@dataclass
class TopicInfo:
    message_type: type[Message] | None
    stream_name: str
    stamped: bool
    metadata: dict[str, str]


@dataclass
class RecordReport:
    """What a recording run did, per topic (raw and derived)."""

    received: dict[str, int] = field(default_factory=dict)
    written: dict[str, int] = field(default_factory=dict)
    bytes_written: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, dict[str, int]] = field(default_factory=dict)
    files: list[str] = field(default_factory=list)
    duration_s: float = 0.0
    queue_high_water_bytes: int = 0

    @property
    def total_written(self) -> int:
        return sum(self.written.values())

    @property
    def total_dropped(self) -> int:
        """Recorded data lost: raw messages received and not written (never a skipped Foxglove view)."""
        return sum(n for d in self.dropped.values() for r, n in d.items() if r not in DERIVED_DROP_REASONS)

    @property
    def views_skipped(self) -> dict[str, int]:
        """Derived Foxglove views not computed, by reason (``foxglove_behind``: the Foxglove thread fell behind
        and newer messages superseded them; ``foxglove_error``): the raw messages they derive from are recorded."""
        out: dict[str, int] = {}
        for d in self.dropped.values():
            for r, n in d.items():
                if r in DERIVED_DROP_REASONS:
                    out[r] = out.get(r, 0) + n
        return out

    def to_dict(self) -> dict:
        return {
            "files": self.files,
            "duration_s": round(self.duration_s, 3),
            "messages_written": self.total_written,
            "messages_dropped": self.total_dropped,
            "views_skipped": sum(self.views_skipped.values()),
            "views_skipped_by_reason": self.views_skipped,
            "bytes_written": sum(self.bytes_written.values()),
            "queue_high_water_bytes": self.queue_high_water_bytes,
            "topics": {
                t: {
                    "received": self.received.get(t, 0),
                    "written": self.written.get(t, 0),
                    "bytes": self.bytes_written.get(t, 0),
                    "dropped": {r: n for r, n in self.dropped.get(t, {}).items() if r not in DERIVED_DROP_REASONS},
                }
                for t in sorted(set(self.received) | set(self.written) | set(self.dropped))
                if t in self.received or t in self.written or self._raw_drops(t)
            },
        }

    def _raw_drops(self, topic: str) -> bool:
        return any(r not in DERIVED_DROP_REASONS for r in self.dropped.get(topic, {}))


class Recorder:
    """Subscribes to ``keys`` on ``session`` and writes every sample to ``writer`` (a RecordingWriter)."""

    def __init__(
        self,
        session: zenoh.Session,
        keys: Iterable[str],
        writer,
        foxglove: bool = True,
        deriver_options: DeriverOptions | None = None,
        queue: RawQueue | None = None,
        derived_capacity: int = DEFAULT_DERIVED_QUEUE,
        counters_for: Callable[[str], StreamCounters] | None = None,
    ) -> None:
        self.session = session
        self.keys = list(keys)
        self.writer = writer
        self.queue = queue or RawQueue()
        self._own_counters: dict[str, StreamCounters] = {}
        self._counters_for = counters_for or self._local_counters
        self._topics: dict[str, TopicInfo] = {}
        self._subs: list = []
        self._closing = threading.Event()
        self.error: BaseException | None = None
        self._started = 0.0
        self._deriver = FoxgloveDeriver(deriver_options) if foxglove else None
        self._derived_in: KeyedLatestChannel | None = None
        self._derived_out: deque[tuple[Derived, int, str]] = deque()
        self._derived_thread: threading.Thread | None = None
        if self._deriver is not None:
            self._derived_in = KeyedLatestChannel(derived_capacity, self._on_derived_superseded)
        self._writer_thread = threading.Thread(target=self._write_loop, name="record-writer", daemon=True)
        self._derive_stop = threading.Event()  # set by the writer once the raw queue is drained
        self._counter_lock = threading.Lock()

    # ---- counters ------------------------------------------------------------------------------------------
    def _local_counters(self, key: str) -> StreamCounters:
        if key not in self._own_counters:
            self._own_counters[key] = StreamCounters(key)
        return self._own_counters[key]

    def counters(self, topic: str) -> StreamCounters:
        with self._counter_lock:
            return self._counters_for(topic)

    def _on_derived_superseded(self, _reason: str) -> None:
        self.counters("foxglove").on_dropped(DROP_DERIVED_BEHIND)

    # ---- lifecycle -------------------------------------------------------------------------------------------
    def start(self) -> None:
        self._started = time.monotonic()
        self._writer_thread.start()
        if self._deriver is not None:
            self._derived_thread = threading.Thread(target=self._derive_loop, name="record-foxglove", daemon=True)
            self._derived_thread.start()
        for key in self.keys:
            self._subs.append(self.session.declare_subscriber(key, self._on_sample))
        log.info("subscribed to %s", ", ".join(self.keys))

    def stop(self, timeout: float = _STOP_TIMEOUT_S) -> None:
        """Stop receiving, write everything already received, stop the threads. Idempotent."""
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:
                log.debug("undeclare failed", exc_info=True)
        self._subs.clear()
        self._closing.set()
        if self._writer_thread.is_alive():
            self._writer_thread.join(timeout)
            if self._writer_thread.is_alive():
                log.error("writer did not finish within %.0f s; %d messages still queued", timeout, len(self.queue))

    @property
    def alive(self) -> bool:
        return self._writer_thread.is_alive() and self.error is None

    # ---- receive (Zenoh thread) ------------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        t = time.time_ns()
        topic = str(sample.key_expr)
        counters = self.counters(topic)
        counters.on_received()
        item = Incoming(topic, sample.payload.to_bytes(), str(sample.encoding), t)
        if not self.queue.put(item):
            counters.on_dropped(DROP_QUEUE_FULL)

    # ---- write (writer thread) -------------------------------------------------------------------------------
    def _topic_info(self, item: Incoming) -> TopicInfo:
        info = self._topics.get(item.topic)
        if info is None:
            st = stream_for_topic(item.topic)
            mtype = message_type_for(item.topic, item.encoding)
            meta = {CHANNEL_ZENOH_ENCODING: item.encoding}
            if st is not None:
                meta[CHANNEL_STREAM] = st.name
            if mtype is None:
                log.warning("%s: encoding '%s' names no known protobuf type; recorded without schema",
                            item.topic, item.encoding)  # fmt: skip
            info = TopicInfo(mtype, st.name if st else "", has_harvest_header(mtype), meta)
            self._topics[item.topic] = info
        return info

    def _write_item(self, item: Incoming) -> None:
        info = self._topic_info(item)
        publish = header_stamp_ns(item.payload) if info.stamped else None
        self.writer.write(item.topic, item.payload, item.log_time_ns, publish, info.message_type, info.metadata)
        self.counters(item.topic).on_processed()
        if self._derived_in is not None and info.stream_name in FoxgloveDeriver.STREAMS:
            self._derived_in.put(item.topic, item)  # per topic: joint states never push out a frame

    def _drain_derived(self) -> None:
        while self._derived_out:
            derived, log_time, source = self._derived_out.popleft()
            meta = {CHANNEL_DERIVED_FROM: source}
            self.writer.write_derived(derived.topic, derived.message, log_time, derived.publish_time_ns or None, meta)
            self.counters(derived.topic).on_processed()

    def _write_loop(self) -> None:
        try:
            while True:
                batch = self.queue.get_batch(_POLL_S)
                for item in batch:
                    self._write_item(item)
                self._drain_derived()
                self.writer.maybe_flush()
                if self._closing.is_set() and not batch and not len(self.queue):
                    break
            self._derive_stop.set()
            if self._derived_thread is not None:
                self._derived_thread.join(_STOP_TIMEOUT_S)
            self._drain_derived()
            self.writer.flush()
        except BaseException as exc:  # disk full, permissions: surfaced to the service loop, which exits
            self.error = exc
            log.exception("recording failed")

    # ---- Foxglove (derive thread) ---------------------------------------------------------------------------
    def _derive_loop(self) -> None:
        assert self._derived_in is not None and self._deriver is not None
        while True:
            item = self._derived_in.get(_POLL_S)
            if item is None:
                if self._derive_stop.is_set() and not len(self._derived_in):
                    return
                continue
            info = self._topics[item.topic]
            try:
                assert info.message_type is not None  # only streams of known types are derived (_route)
                msg = info.message_type.FromString(item.payload)
                for d in self._deriver.derive(item.topic, info.stream_name, msg):
                    self._derived_out.append((d, item.log_time_ns, item.topic))
            except Exception as exc:  # malformed payloads are recorded raw; only their Foxglove view is lost
                self.counters("foxglove").on_dropped(DROP_DERIVED_ERROR)
                log.debug("no Foxglove view of %s: %s", item.topic, exc)

    # ---- report ------------------------------------------------------------------------------------------------
    def report(self, counters: dict[str, StreamCounters] | None = None) -> RecordReport:
        rep = RecordReport(duration_s=time.monotonic() - self._started if self._started else 0.0)
        all_counters = counters if counters is not None else self._own_counters
        for f in self.writer.files:
            rep.files.append(str(f.path))
            for t, n in f.messages.items():
                rep.written[t] = rep.written.get(t, 0) + n
                rep.bytes_written[t] = rep.bytes_written.get(t, 0) + f.bytes[t]
        for key, c in all_counters.items():
            if c.received:
                rep.received[key] = c.received
            if c.drop_reasons:
                rep.dropped[key] = dict(c.drop_reasons)
        rep.queue_high_water_bytes = self.queue.high_water_bytes
        return rep
