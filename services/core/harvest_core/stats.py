"""Per-stream counters a service reports on its health queryable."""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from collections.abc import Iterable

from harvest.v1 import health_pb2

# States that say something is wrong: the Health a service reports in them always has a ``detail`` (the reason).
NEEDS_REASON = frozenset({health_pb2.HEALTH_DEGRADED, health_pb2.HEALTH_ERROR})


class StreamCounters:
    """Thread-safe counts for one stream (received, processed, published, malformed, dropped by reason)."""

    def __init__(self, key: str, rate_window_s: float = 5.0) -> None:
        self.key = key
        self._lock = threading.Lock()
        self.received = 0
        self.processed = 0
        self.published = 0
        self.malformed = 0
        self.drop_reasons: Counter[str] = Counter()
        self._window_s = rate_window_s
        self._arrivals: deque[float] = deque()

    def _arrive(self) -> None:
        """Record an arrival and forget those older than the window: amortised O(1) (called under the lock,
        on Zenoh's callback thread, for every message)."""
        now = time.monotonic()
        self._arrivals.append(now)
        cutoff = now - self._window_s
        while self._arrivals[0] < cutoff:
            self._arrivals.popleft()

    def on_received(self) -> None:
        with self._lock:
            self.received += 1
            self._arrive()

    def on_processed(self) -> None:
        with self._lock:
            self.processed += 1

    def on_published(self) -> None:
        with self._lock:
            self.published += 1
            self._arrive()

    def on_malformed(self, reason: str = "malformed") -> None:
        with self._lock:
            self.malformed += 1
            self.drop_reasons[reason] += 1

    def on_dropped(self, reason: str) -> None:
        with self._lock:
            self.drop_reasons[reason] += 1

    @property
    def dropped(self) -> int:
        with self._lock:
            return sum(n for r, n in self.drop_reasons.items()) - self.malformed

    def rate_hz(self) -> float:
        with self._lock:
            now = time.monotonic()
            recent = [t for t in self._arrivals if t >= now - self._window_s]
        if len(recent) < 2:
            return 0.0
        span = now - recent[0]
        return (len(recent) - 1) / span if span > 0 else 0.0

    def to_proto(self) -> health_pb2.StreamStats:
        rate = self.rate_hz()
        with self._lock:
            msg = health_pb2.StreamStats(
                key=self.key,
                received=self.received,
                processed=self.processed,
                published=self.published,
                malformed=self.malformed,
                dropped=sum(self.drop_reasons.values()) - self.malformed,
                rate_hz=rate,
            )
            msg.drop_reasons.update(dict(self.drop_reasons))
        return msg


def default_reason(streams: Iterable[health_pb2.StreamStats], most: int = 3) -> str:
    """What the counters say went wrong, for a DEGRADED/ERROR state reported without a reason: the streams that
    dropped or refused payloads, most dropped first, with their drop reasons."""
    troubled = sorted(
        (s for s in streams if s.dropped or s.malformed), key=lambda s: s.dropped + s.malformed, reverse=True
    )
    if not troubled:
        return "no reason given; no stream counted drops or malformed payloads"
    parts = []
    for s in troubled[:most]:
        why = ", ".join(f"{r} {n}" for r, n in sorted(s.drop_reasons.items(), key=lambda kv: -kv[1]))
        parts.append(f"{s.key}: {s.dropped} dropped, {s.malformed} malformed" + (f" ({why})" if why else ""))
    more = f"; {len(troubled) - most} more streams" if len(troubled) > most else ""
    return "no reason given; " + "; ".join(parts) + more
