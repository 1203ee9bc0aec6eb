"""The camera's connection state machine, without transport: open, read, lose the device, reopen.

:class:`CameraRunner` turns a :class:`~harvest_camera.source.FrameSource` into a stream of captures and a
health state with a reason. A read error or ``frame_timeout_s`` without a frame closes the source and
reports DEGRADED; reopening is attempted every ``reconnect_period_s`` until it succeeds, and the state returns
to OK with the first frame after it. ``step`` never blocks longer than ``poll_s`` (plus one read), so the
service notices its stop event.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from enum import Enum

from .config import CameraConfig
from .errors import CameraError, FrameTimeout, SourceExhausted
from .source import Capture, FrameSource

log = logging.getLogger(__name__)


class State(Enum):
    STARTING = "starting"
    OK = "ok"
    DEGRADED = "degraded"


class CameraRunner:
    def __init__(
        self,
        source: FrameSource,
        cfg: CameraConfig,
        clock: Callable[[], float] = time.monotonic,
        poll_s: float = 0.1,
    ) -> None:
        self.source = source
        self.cfg = cfg
        self.clock = clock
        self.poll_s = poll_s
        self.state = State.STARTING
        self.reason = "not opened yet"
        self.is_open = False
        self.reconnects = 0  # successful reopenings after a loss
        self.failures = 0  # failed open attempts
        self.throttled = 0  # captures read but not published (publish_rate_hz)
        self._next_attempt = clock()
        self._last_frame = clock()
        self._last_publish = -1e18
        self._arrivals: deque[float] = deque(maxlen=61)
        self._lost_once = False

    # ---- state ---------------------------------------------------------------------------------------
    def _degrade(self, reason: str) -> None:
        if self.state is not State.DEGRADED or reason != self.reason:
            log.warning("%s: %s", self.source.description, reason)
        self.state, self.reason = State.DEGRADED, reason

    def _lose(self, reason: str) -> None:
        self.source.close()
        self.is_open = False
        self._lost_once = True
        self._degrade(reason)
        self._next_attempt = self.clock() + self.cfg.reconnect_period_s

    @property
    def measured_fps(self) -> float:
        if len(self._arrivals) < 2 or self._arrivals[-1] <= self._arrivals[0]:
            return 0.0
        return (len(self._arrivals) - 1) / (self._arrivals[-1] - self._arrivals[0])

    # ---- one step ------------------------------------------------------------------------------------
    def _try_open(self, stop: threading.Event) -> bool:
        delay = self._next_attempt - self.clock()
        if delay > 0:
            stop.wait(min(delay, self.poll_s))
            return False
        try:
            self.source.open()
        except CameraError as exc:
            self.failures += 1
            self._next_attempt = self.clock() + self.cfg.reconnect_period_s
            self._degrade(f"cannot open {self.source.description}: {exc}")
            return False
        self.is_open = True
        if self._lost_once:
            self.reconnects += 1
        self._last_frame = self.clock()
        log.info("%s open", self.source.description)
        return True

    def step(self, stop: threading.Event) -> Capture | None:
        """Return the next capture to publish, or None (waiting, throttled, or the device is lost).

        Raises :class:`SourceExhausted` when a non-looping folder is done."""
        if not self.is_open and not self._try_open(stop):
            return None
        try:
            cap = self.source.read(min(self.poll_s, self.cfg.frame_timeout_s))
        except FrameTimeout as exc:
            silent = self.clock() - self._last_frame
            if silent >= self.cfg.frame_timeout_s:
                self._lose(f"no frames for {silent:.1f} s from {self.source.description} ({exc}); reconnecting")
            return None
        except SourceExhausted:
            raise
        except CameraError as exc:
            self._lose(f"read failed: {exc}; reconnecting")
            return None
        now = self.clock()
        self._last_frame = now
        self._arrivals.append(now)
        if self.state is not State.OK:
            if self.state is State.DEGRADED:
                log.info("%s recovered (reconnect %d)", self.source.description, self.reconnects)
            self.state, self.reason = State.OK, ""
        rate = self.cfg.publish_rate_hz
        if rate > 0 and now - self._last_publish < 1.0 / rate - 1e-4:
            self.throttled += 1
            return None
        self._last_publish = now
        return cap
