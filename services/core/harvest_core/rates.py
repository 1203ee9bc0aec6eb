"""Rate and bandwidth of live streams from arrival times: what `harvest topics` and `harvest hz` print.

Pure: arrivals are (monotonic seconds, bytes) handed in by the caller (a Zenoh callback, or a test with made-up
timestamps); nothing here reads a clock or imports Zenoh.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class RateStats:
    """Inter-arrival statistics over a window of arrivals, as ``ros2 topic hz`` reports them."""

    rate_hz: float  # 1 / mean inter-arrival
    mean_s: float
    min_s: float
    max_s: float
    std_s: float  # population standard deviation of the inter-arrival times
    window: int  # arrivals the statistics are over


def rate_stats(arrivals_s: Sequence[float]) -> RateStats | None:
    """Statistics of the gaps between consecutive arrival times (seconds, ascending); None below two arrivals."""
    if len(arrivals_s) < 2:
        return None
    gaps = [b - a for a, b in zip(arrivals_s, arrivals_s[1:], strict=False)]
    mean = sum(gaps) / len(gaps)
    std = math.sqrt(sum((g - mean) ** 2 for g in gaps) / len(gaps))
    return RateStats(
        rate_hz=1.0 / mean if mean > 0 else math.inf,
        mean_s=mean,
        min_s=min(gaps),
        max_s=max(gaps),
        std_s=std,
        window=len(arrivals_s),
    )


class HzMeter:
    """The last ``window`` arrival times of one subscription (thread-safe: Zenoh calls :meth:`arrive` from its
    own threads) and how many arrived in all."""

    def __init__(self, window: int = 10_000) -> None:
        if window < 2:
            raise ValueError("window must be >= 2 arrivals")
        self._arrivals: deque[float] = deque(maxlen=window)
        self._lock = threading.Lock()
        self.total = 0

    def arrive(self, t_s: float) -> None:
        with self._lock:
            self._arrivals.append(t_s)
            self.total += 1

    def stats(self) -> RateStats | None:
        with self._lock:
            arrivals = list(self._arrivals)
        return rate_stats(arrivals)


@dataclass(frozen=True)
class TopicStats:
    """One key heard during a measurement window."""

    key: str
    messages: int
    bytes_total: int
    rate_hz: float
    bandwidth_bps: float  # bytes per second over the whole window
    encoding: str


class TopicMeter:
    """Per key: message count, bytes and first/last arrival (thread-safe), for `harvest topics`."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        # key -> [messages, bytes, first arrival s, last arrival s, encoding]
        self._keys: dict[str, list] = {}

    def arrive(self, key: str, size_bytes: int, t_s: float, encoding: str = "") -> None:
        with self._lock:
            row = self._keys.get(key)
            if row is None:
                self._keys[key] = [1, size_bytes, t_s, t_s, encoding]
            else:
                row[0] += 1
                row[1] += size_bytes
                row[3] = t_s

    def summary(self, window_s: float) -> list[TopicStats]:
        """Every key heard, sorted, over a window of ``window_s`` seconds. The rate is from the span between the
        first and last arrival (so the window's phase does not bias it); a key heard once shows 1 / window."""
        if window_s <= 0:
            raise ValueError("window_s must be > 0")
        with self._lock:
            keys = {k: list(v) for k, v in self._keys.items()}
        out = []
        for key, (n, size, first, last, encoding) in sorted(keys.items()):
            span = last - first
            rate = (n - 1) / span if n > 1 and span > 0 else n / window_s
            out.append(TopicStats(key, n, size, rate, size / window_s, encoding))
        return out


def format_bandwidth(bytes_per_s: float) -> str:
    """``512 B/s``, ``27.6 kB/s``, ``1.20 MB/s`` (decimal units, as network rates are quoted)."""
    for unit, scale in (("GB/s", 1e9), ("MB/s", 1e6), ("kB/s", 1e3)):
        if bytes_per_s >= scale:
            value = bytes_per_s / scale
            return f"{value:.2f} {unit}" if value < 10 else f"{value:.1f} {unit}"
    return f"{bytes_per_s:.0f} B/s"
