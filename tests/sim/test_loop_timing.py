"""A slow physics-loop iteration names its slow phases and tells GIL contention from a busy machine."""

from __future__ import annotations

from harvest_sim.loop_timing import LoopTiming


class Clock:
    def __init__(self) -> None:
        self.wall = self.pcpu = self.tcpu = 0.0

    def advance(self, wall: float, pcpu: float = 0.0, tcpu: float = 0.0) -> None:
        self.wall += wall
        self.pcpu += pcpu
        self.tcpu += tcpu


def _timing(c: Clock) -> LoopTiming:
    return LoopTiming(lambda: c.wall, lambda: c.pcpu, lambda: c.tcpu)


def test_a_busy_machine_is_told_from_gil_contention() -> None:
    c = Clock()
    t = _timing(c)
    c.advance(0.002, 0.002, 0.002)
    t.mark("commands")
    c.advance(0.200, 0.010, 0.005)  # the process hardly ran: the OS gave the CPU to others
    t.mark("step")
    text = t.explain()
    assert text.startswith("step 200 ms, commands 2 ms") and "machine busy" in text

    t.start()
    c.advance(0.180, 0.175, 0.004)  # another thread of this process ran all along: the GIL
    t.mark("publish")
    assert "publish 180 ms" in t.explain() and "GIL" in t.explain()

    t.start()
    c.advance(0.150, 0.150, 0.148)  # this thread itself computed
    t.mark("requests")
    assert "this thread computed" in t.explain() and "requests 150 ms" in t.explain()
