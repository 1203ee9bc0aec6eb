"""When the simulator captures a frame: the frame clock in sim time, and the hand-over to the renderer.

Pure (no Zenoh, no MuJoCo): :class:`FrameScheduler` is told the sim time after each physics step and hands a
capture to a renderer (:class:`~harvest_sim.frame_worker.FrameWorker`, or a test's stand-in with ``busy``,
``wait_idle()`` and ``submit(capture) -> bool``). Paced, a capture that finds the renderer busy is retried on the
next step (the frame is late, the joint stream is not); unpaced the scheduler waits for the renderer, so the
number of frames per sim second stays as configured. The next capture is due one period after the last one, and
late captures do not pile up.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

__all__ = ["FrameScheduler"]


class Renderer(Protocol):
    @property
    def busy(self) -> bool: ...

    def wait_idle(self) -> object: ...

    def submit(self, capture: Any) -> bool: ...


class FrameScheduler:
    """``wait_for_renderer``: unpaced runs (``time_scale`` 0) wait for the renderer instead of retrying."""

    def __init__(self, frame_rate_hz: float, wait_for_renderer: bool = False) -> None:
        self.period_s = 1.0 / frame_rate_hz
        self.wait_for_renderer = wait_for_renderer
        self.next_s = 0.0

    def restart(self, time_s: float) -> None:
        """A new scene (a reset): its first frame is due at once."""
        self.next_s = time_s

    def due(self, time_s: float) -> bool:
        return time_s + 1e-9 >= self.next_s

    def offer(self, time_s: float, renderer: Renderer, capture: Callable[[], Any]) -> Any | None:
        """The capture handed to ``renderer`` at sim time ``time_s``, or None (none due, or the renderer busy or
        refusing it). ``capture()`` is called only when the renderer will take it."""
        if not self.due(time_s):
            return None
        if self.wait_for_renderer:
            renderer.wait_idle()
        cap = None if renderer.busy else capture()
        if cap is None or not renderer.submit(cap):
            return None
        # the next capture is due one period after this one (late captures do not pile up)
        self.next_s = max(self.next_s + self.period_s, time_s + 0.5 * self.period_s)
        return cap
