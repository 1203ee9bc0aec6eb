"""Per-stream counters a service reports on its health queryable."""

from __future__ import annotations

import threading
import time
from collections import Counter, deque

from harvest.v1 import health_pb2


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
