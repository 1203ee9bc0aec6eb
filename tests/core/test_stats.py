"""StreamCounters and the health sequence under load: O(1) per message, unique seqs across threads."""

from __future__ import annotations

import threading
import time

import pytest

from harvest_core import stats
from harvest_core.config import ServiceConfig
from harvest_core.service import ServiceNode
from harvest_core.stats import StreamCounters


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_arrivals_cost_o1_per_message_with_a_full_window(monkeypatch: pytest.MonkeyPatch) -> None:
    clock = _Clock()
    monkeypatch.setattr(stats.time, "monotonic", clock)
    c = StreamCounters("k", rate_window_s=5.0)
    for _ in range(5000):  # 1 kHz for the whole window
        c.on_received()
        clock.t += 1e-3
    n = 20000  # every further message expires the oldest (its cost per message: benchmarks/bench_bounds.py)
    for _ in range(n):
        c.on_received()
        clock.t += 1e-3
    assert 5000 <= len(c._arrivals) <= 5001  # the window's arrivals, no more
    assert c.rate_hz() == pytest.approx(1000.0, rel=1e-3)
    assert c.received == 25000


class _SlowInt(int):
    """An int whose increment yields the GIL: two unguarded ``seq += 1`` interleave every time."""

    def __add__(self, other: int) -> _SlowInt:
        time.sleep(1e-4)
        return _SlowInt(int(self) + other)


def test_health_seqs_are_unique_across_threads() -> None:
    node = ServiceNode("t", ServiceConfig(), session=None)  # health() needs no session
    node._health_seq = _SlowInt(0)
    seqs: list[int] = []
    lock = threading.Lock()

    def work() -> None:
        got = [node.health().header.seq for _ in range(50)]
        with lock:
            seqs.extend(got)

    threads = [threading.Thread(target=work) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert sorted(seqs) == list(range(200))
