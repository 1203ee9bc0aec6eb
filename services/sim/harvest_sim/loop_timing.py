"""Where a slow iteration of the physics loop spent its time, so that a joint-stream pause says its cause.

Each iteration marks its phases; when the iteration turns out slow, :meth:`LoopTiming.explain` names the
phases that took long and whether the process was running meanwhile: the process's CPU time over the
iteration beside its wall time tells a pause spent computing in this process (another thread holding the GIL,
e.g. rendering, or a slow step) from one where the OS ran something else (an oversubscribed machine)."""

from __future__ import annotations

import time
from collections.abc import Callable

__all__ = ["LoopTiming"]


class LoopTiming:
    def __init__(
        self,
        wall: Callable[[], float] = time.monotonic,
        process_cpu: Callable[[], float] = time.process_time,
        thread_cpu: Callable[[], float] = time.thread_time,
    ) -> None:
        self._wall, self._pcpu, self._tcpu = wall, process_cpu, thread_cpu
        self._phases: list[tuple[str, float]] = []
        self.start()

    def start(self) -> None:
        """Begin an iteration."""
        self._t0 = self._last = self._wall()
        self._p0, self._th0 = self._pcpu(), self._tcpu()
        self._phases.clear()

    def mark(self, phase: str) -> None:
        """The phase that just ended."""
        now = self._wall()
        self._phases.append((phase, now - self._last))
        self._last = now

    def explain(self, top: int = 3) -> str:
        """E.g. ``step 212 ms, publish 3 ms, pace 2 ms; wall 219 ms, process CPU 208 ms (this thread 15 ms):
        other threads of this process ran``."""
        wall = self._wall() - self._t0
        pcpu, tcpu = self._pcpu() - self._p0, self._tcpu() - self._th0
        phases = sorted(self._phases, key=lambda p: -p[1])[:top]
        where = ", ".join(f"{name} {1e3 * s:.0f} ms" for name, s in phases)
        if pcpu >= 0.5 * wall:
            cause = "other threads of this process ran (GIL)" if pcpu - tcpu >= 0.5 * wall else "this thread computed"
        else:
            cause = "the process waited for a CPU (machine busy)"
        return (
            f"{where}; wall {1e3 * wall:.0f} ms, process CPU {1e3 * pcpu:.0f} ms (this thread {1e3 * tcpu:.0f} ms): "
            f"{cause}"
        )
