"""The robot clock as a client of the network sees it, to stamp the commands it sends.

Stamps are on the robot clock (docs/conventions.md): the arm refuses an ArmCommand older than its
``command_ttl_s`` or stamped ahead of the robot clock. A client that is not the robot reads the clock from the
robot's own joint states: the newest one's stamp plus the wall time since it arrived (states come at >= 100 Hz,
so the estimate is off by at most the time since the last one times the difference of the clock rates).
"""

from __future__ import annotations

import threading
import time

import zenoh
from google.protobuf.message import Message

from .keys import stream
from .pubsub import TypedSubscriber


def estimate_ns(stamp_ns: int, arrived_monotonic_s: float, now_monotonic_s: float) -> int:
    """The robot clock at ``now_monotonic_s`` from a state stamped ``stamp_ns`` that arrived at
    ``arrived_monotonic_s`` (never before the stamp); 0 for an unstamped state."""
    if stamp_ns <= 0:
        return 0
    return int(stamp_ns) + max(0, int((now_monotonic_s - arrived_monotonic_s) * 1e9))


class RobotClock:
    """``now_ns()``: the robot clock of ``robot`` estimated from its ``arm/joint_state`` stream."""

    def __init__(self, session: zenoh.Session, robot: str) -> None:
        self._cond = threading.Condition()
        self._stamp_ns = 0
        self._arrived_s = 0.0
        js = stream("joint_state")
        self._sub = TypedSubscriber(session, js.key(robot), js.message, js.delivery, on_message=self._on_state)

    def _on_state(self, item) -> None:
        stamp = int(item.message.header.stamp_ns)
        if stamp <= 0:
            return
        with self._cond:
            self._stamp_ns, self._arrived_s = stamp, time.monotonic()
            self._cond.notify_all()

    def now_ns(self, wait_s: float = 0.0) -> int:
        """The robot clock now; waits up to ``wait_s`` for a first joint state; 0 when none came (a command
        stamped 0 is refused by the arm as unstamped, with that reason)."""
        with self._cond:
            if not self._stamp_ns and wait_s > 0:
                self._cond.wait_for(lambda: self._stamp_ns > 0, timeout=wait_s)
            if not self._stamp_ns:
                return 0
            return estimate_ns(self._stamp_ns, self._arrived_s, time.monotonic())

    def stamp(self, msg: Message, wait_s: float = 2.0) -> Message:
        """Set ``msg.header.stamp_ns`` to the robot clock now; returns ``msg``."""
        msg.header.stamp_ns = self.now_ns(wait_s)
        return msg

    def close(self) -> None:
        self._sub.close()

    def __enter__(self) -> RobotClock:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
