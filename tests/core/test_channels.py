from __future__ import annotations

import threading
import time

from harvest_core.channels import FifoChannel, KeyedLatestChannel, LatestChannel
from harvest_core.stats import StreamCounters


def test_latest_keeps_newest_and_counts_superseded():
    c = StreamCounters("k")
    ch = LatestChannel(2, c.on_dropped)
    for i in range(5):
        ch.put(i)
    assert [ch.get(0.01), ch.get(0.01), ch.get(0.01)] == [3, 4, None]
    assert c.to_proto().drop_reasons["superseded"] == 3
    assert c.to_proto().dropped == 3


def test_fifo_bounded_and_ordered():
    c = StreamCounters("k")
    ch = FifoChannel(3, c.on_dropped)
    assert all(ch.put(i) for i in range(3))
    assert not ch.put(99)
    assert [ch.get(0.01) for _ in range(4)] == [0, 1, 2, None]
    assert c.to_proto().drop_reasons["queue_full"] == 1


def test_get_wakes_on_put_and_close():
    ch = LatestChannel()
    threading.Timer(0.05, ch.put, args=("x",)).start()
    assert ch.get(5.0) == "x"
    threading.Timer(0.05, ch.close).start()
    t = time.monotonic()
    assert ch.get(5.0) is None
    assert time.monotonic() - t < 4.0


def test_keyed_latest_supersedes_only_within_a_key():
    dropped: list[str] = []
    ch: KeyedLatestChannel[str] = KeyedLatestChannel(2, dropped.append)
    ch.put("frames", "f0")
    for i in range(50):  # a fast stream floods the channel
        ch.put("joints", f"j{i}")
    ch.put("frames", "f1")
    assert dropped == ["joints"] * 48
    assert [ch.get(0.0) for _ in range(5)] == ["f0", "j48", "j49", "f1", None]  # arrival order across keys
    ch.close()
    assert ch.get(5.0) is None  # closed and empty: no wait
