"""Heartbeats of a commander and the robot-side watchdog that stops the robot without them.

A liveliness token disappears within milliseconds when a process dies, but a *frozen* one (stopped, deadlocked,
a stalled control loop) keeps its token until its lease expires (10 s by default). So the commander also beats:
:class:`HeartbeatSender` publishes a ``Heartbeat`` on ``harvest/<robot>/heartbeat/<service>`` from the loop
that proves it is in control, at most once per period. The robot side keeps a :class:`HeartbeatWatchdog`: armed
by the first beat, it trips once when no beat came for longer than its period (or when told the commander is
gone), and stays tripped until the commander beats again. What "stop the robot" means is the robot side's
business; the watchdog only says when, and why.

A beat over the network is valid only when it names its sender: ``session_id`` (the sender's Zenoh session id)
and ``header.seq``, a counter from 1 that increases with every beat. The watchdog follows one identity: a beat
without an identity (parseable junk) never feeds it, a counter that does not increase for its identity (a replay,
or a second sender using that identity) and a second identity beating beside the first (a second client that
declared the commander's liveliness token) are a *conflict*: the watchdog trips, says why, and feeds again only
once a single identity has beaten alone, with increasing counters, for ``conflict_window_s``. In-process beats
(the Franka backend's watchdog, beaten by the service loop itself) need no identity (:meth:`HeartbeatWatchdog.beat`).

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
        identity: str = "",
    ) -> None:
        if period_s <= 0:
            raise ValueError(f"heartbeat period must be > 0, got {period_s}")
        self.service, self.robot_id, self.period_s = service, robot_id, period_s
        self.identity = identity  # the sender's Zenoh session id: the watchdog follows it
        self._put = put
        self._clock = clock
        self._last_s: float | None = None
        self.seq = 1  # the counter starts at 1: a default (zero) seq is what junk carries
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
                msg = health_pb2.Heartbeat(service=self.service, period_s=self.period_s, session_id=self.identity)
                msg.header.robot_id, msg.header.seq, msg.header.stamp_ns = self.robot_id, self.seq, time.time_ns()
                try:
                    self._put(msg)
                except Exception:  # a failed beat is a missed beat; the watchdog allows for several
                    log.debug("heartbeat publish failed", exc_info=True)
            self.seq += 1
            return True


def heartbeat_problem(msg: health_pb2.Heartbeat, service: str, robot_id: str) -> tuple[str, str] | None:
    """(counter reason, detail) why a received Heartbeat is no beat of ``service`` on ``robot_id``, or None."""
    if msg.header.robot_id != robot_id:
        return "wrong_robot", f"beat for robot {msg.header.robot_id!r}, this is {robot_id!r}"
    if msg.service != service:
        return "wrong_service", f"beat of {msg.service!r}, the commander is {service!r}"
    if not msg.session_id:
        return "no_identity", "no session_id: a beat must name its sender"
    if msg.header.seq == 0:
        return "no_counter", "no header.seq: a beat must carry its counter (from 1)"
    return None


def short_id(identity: str) -> str:
    return identity[:8] or "?"


class HeartbeatWatchdog:
    """Thread-safe: beats and losses arrive on transport threads, :meth:`check` runs in the robot's loop."""

    def __init__(
        self,
        commander: str,
        period_s: float,
        clock: Callable[[], float] = time.monotonic,
        conflict_window_s: float | None = None,
    ) -> None:
        if period_s <= 0:
            raise ValueError(f"watchdog period must be > 0, got {period_s}")
        self.commander, self.period_s = commander, period_s
        # an identity silent this long is gone; a conflict ends after this long without another one
        self.conflict_window_s = 2.0 * period_s if conflict_window_s is None else conflict_window_s
        self._clock = clock
        self._lock = threading.Lock()
        self._last_beat_s: float | None = None  # None: never beaten (not armed)
        self._lost_reason = ""  # set by lose(): reported at the next check
        self._tripped = False
        self.trips = 0
        self.last_reason = ""
        self.beats = 0
        self._identities: dict[str, tuple[int, float]] = {}  # identity -> (last counter, last seen)
        self.identity = ""  # the identity the watchdog follows
        self._conflict_s: float | None = None  # when the last conflict was seen
        self.conflict_reason = ""
        self.conflicts = 0

    def beat(self) -> None:
        """A beat from inside the process (no identity to check)."""
        with self._lock:
            self._feed()

    def _feed(self) -> None:
        self._last_beat_s = self._clock()
        self._tripped, self._lost_reason = False, ""
        self.beats += 1

    def beat_message(self, msg: health_pb2.Heartbeat, robot_id: str) -> str | None:
        """Feed a received Heartbeat; the counter reason when it does not feed the watchdog (None when it does)."""
        why = heartbeat_problem(msg, self.commander, robot_id)
        if why is not None:
            log.debug("heartbeat ignored: %s", why[1])
            return why[0]
        return self.beat_from(msg.session_id, int(msg.header.seq))

    def beat_from(self, identity: str, counter: int) -> str | None:
        """A beat of ``identity`` with its ``counter``; the counter reason when it does not feed (None when it does)."""
        with self._lock:
            now = self._clock()
            for other, (_, seen) in list(self._identities.items()):
                if other != identity and now - seen > self.conflict_window_s:
                    del self._identities[other]  # gone (a killed or restarted commander)
            last = self._identities.get(identity)
            if last is not None and counter <= last[0]:
                self._conflict(
                    now,
                    f"the heartbeat counter of {self.commander} {short_id(identity)} went from {last[0]} to {counter} "
                    "(a replay, or a second sender with its identity)",
                )
                return "stale_counter"
            self._identities[identity] = (counter, now)
            others = [k for k in self._identities if k != identity]
            if others:
                self._conflict(
                    now,
                    f"two senders beat for {self.commander}: {short_id(others[0])} and {short_id(identity)} "
                    "(a second client with the commander's name)",
                )
                return "second_identity"
            if self._conflict_s is not None and now - self._conflict_s <= self.conflict_window_s:
                return "conflict"  # one sender again, but not for long enough
            self._conflict_s, self.conflict_reason = None, ""
            if identity != self.identity:
                if self.identity:
                    log.info("heartbeat: %s %s follows %s", self.commander, short_id(identity), short_id(self.identity))
                self.identity = identity
            self._feed()
            return None

    def _conflict(self, now: float, reason: str) -> None:
        if self._conflict_s is None or now - self._conflict_s > self.conflict_window_s:
            self.conflicts += 1
            log.warning("heartbeat conflict: %s", reason)
        self._conflict_s, self.conflict_reason = now, reason

    @property
    def in_conflict(self) -> bool:
        with self._lock:
            return self._conflict_s is not None and self._clock() - self._conflict_s <= self.conflict_window_s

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
        """True from a trip (or a conflict) until the next beat that feeds: commands are refused meanwhile."""
        with self._lock:
            return self._tripped or self._conflict_s is not None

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
            if not reason and self._conflict_s is not None:
                reason = f"heartbeat conflict: {self.conflict_reason}"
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
