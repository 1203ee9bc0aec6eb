"""Heartbeats of a commander and the robot-side watchdog that stops the robot without them.

A liveliness token disappears within milliseconds when a process dies, but a *frozen* one (stopped, deadlocked,
a stalled control loop) keeps its token until its lease expires (10 s by default). So the commander also beats:
:class:`HeartbeatSender` publishes a ``Heartbeat`` on ``harvest/<robot>/heartbeat/<service>`` from the loop
that proves it is in control, at most once per period. The robot side keeps a :class:`HeartbeatWatchdog`: armed
by the first beat, it trips once when no beat came for longer than its period (or when told the commander is
gone), and stays tripped until the commander beats again. What "stop the robot" means is the robot side's
business; the watchdog only says when, and why.

No Zenoh here: the sender takes a ``put`` callable, the watchdog a clock; :class:`ServiceNode` wires both.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from harvest.v1 import health_pb2

log = logging.getLogger(__name__)


class HeartbeatSender:
    """Beats at most once per ``period_s`` (wall clock); ``beat`` is cheap to call from every loop iteration.
    Thread-safe: a service may also force a beat from the thread that sends a command."""

    def __init__(
        self,
        service: str,
        robot_id: str,
        period_s: float,
        put: Callable[[health_pb2.Heartbeat], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if period_s <= 0:
            raise ValueError(f"heartbeat period must be > 0, got {period_s}")
        self.service, self.robot_id, self.period_s = service, robot_id, period_s
        self._put = put
        self._clock = clock
        self._last_s: float | None = None
        self.seq = 0
        self._listeners: list[Callable[[], None]] = []
        self._lock = threading.Lock()

    def add_listener(self, fn: Callable[[], None]) -> None:
        """Also beat ``fn`` (an in-process watchdog, e.g. the Franka backend's) with every beat."""
        self._listeners.append(fn)

    def beat(self, force: bool = False) -> bool:
        """Send a beat if one is due (or ``force``); True when one was sent."""
        with self._lock:
            now = self._clock()
            if not force and self._last_s is not None and now - self._last_s < self.period_s:
                return False
            self._last_s = now
            for fn in self._listeners:
                fn()
            if self._put is not None:
                msg = health_pb2.Heartbeat(service=self.service, period_s=self.period_s)
                msg.header.robot_id, msg.header.seq, msg.header.stamp_ns = self.robot_id, self.seq, time.time_ns()
                try:
                    self._put(msg)
                except Exception:  # a failed beat is a missed beat; the watchdog allows for several
                    log.debug("heartbeat publish failed", exc_info=True)
            self.seq += 1
            return True


class HeartbeatWatchdog:
    """Thread-safe: beats and losses arrive on transport threads, :meth:`check` runs in the robot's loop."""

    def __init__(self, commander: str, period_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        if period_s <= 0:
            raise ValueError(f"watchdog period must be > 0, got {period_s}")
        self.commander, self.period_s = commander, period_s
        self._clock = clock
        self._lock = threading.Lock()
        self._last_beat_s: float | None = None  # None: never beaten (not armed)
        self._lost_reason = ""  # set by lose(): reported at the next check
        self._tripped = False
        self.trips = 0
        self.last_reason = ""
        self.beats = 0

    def beat(self) -> None:
        with self._lock:
            self._last_beat_s = self._clock()
            self._tripped, self._lost_reason = False, ""
            self.beats += 1

    def lose(self, reason: str) -> None:
        """The commander is gone (its liveliness token disappeared): trip at the next check, armed or not."""
        with self._lock:
            if not self._tripped:
                self._lost_reason = reason

    @property
    def armed(self) -> bool:
        with self._lock:
            return self._last_beat_s is not None

    @property
    def tripped(self) -> bool:
        """True from a trip until the next beat: commands from the lost commander are refused meanwhile."""
        with self._lock:
            return self._tripped

    def silence_s(self) -> float | None:
        """Seconds since the last beat (None before the first)."""
        with self._lock:
            return None if self._last_beat_s is None else self._clock() - self._last_beat_s

    def check(self) -> str | None:
        """The reason to stop the robot, once per loss (None while the commander beats, or is already lost)."""
        with self._lock:
            if self._tripped:
                return None
            reason = self._lost_reason
            if not reason and self._last_beat_s is not None:
                silence = self._clock() - self._last_beat_s
                if silence > self.period_s:
                    reason = f"no heartbeat from {self.commander} for {silence:.3f} s (watchdog {self.period_s:g} s)"
            if not reason:
                return None
            self._tripped, self._lost_reason = True, ""
            self.trips += 1
            self.last_reason = reason
            return reason
