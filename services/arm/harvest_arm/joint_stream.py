"""One source of truth for the robot state: detecting a second publisher on ``arm/joint_state``. Pure.

Zenoh tells a subscriber nothing reliable about who published a sample (its source info is set only by a
publisher that chooses to), so the stream is judged by its physics: one robot's states, in stamp order, never
move a joint further between two stamps than its velocity limit allows. Two interleaved streams (the robot's
and a forger's copies offset in position, or replayed old states) break that at nearly every switch between
them, and put states out of stamp order. A single event happens (a simulator reset teleports the robot; one
forged state among real ones is refused on its own), so the fault needs ``trip_events`` events within
``window_s``; it holds until ``hold_s`` pass without one. While it holds the arm trusts no state: it plans
nothing (``FAILURE_NO_ROBOT_STATE`` with this reason), reports ``ARM_MODE_FAULT`` and health DEGRADED.
"""

from __future__ import annotations

from collections import deque

import numpy as np

TOLERANCE_RAD = 0.02  # measurement noise and quantisation on top of the velocity bound
VELOCITY_SLACK = 1.5  # the limit times this: a real robot never exceeds its limits by half again


class SecondPublisherDetector:
    def __init__(
        self,
        max_velocity_rad_s: np.ndarray,
        window_s: float = 1.0,
        trip_events: int = 3,
        hold_s: float = 2.0,
    ) -> None:
        self.v_max = np.asarray(max_velocity_rad_s, dtype=float)
        self.window_s = window_s
        self.trip_events = trip_events
        self.hold_s = hold_s
        self._events: deque[float] = deque()  # arrival times (monotonic s) of inconsistent states
        self._tripped_s: float | None = None  # last event while tripped
        self.reason = ""
        self.trips = 0

    @staticmethod
    def jump_problem(
        q_last: np.ndarray, stamp_last_ns: int, q: np.ndarray, stamp_ns: int, v_max: np.ndarray
    ) -> str | None:
        """Why ``q`` at ``stamp_ns`` cannot follow ``q_last`` at ``stamp_last_ns`` on one robot, or None."""
        dt = max(0, int(stamp_ns) - int(stamp_last_ns)) / 1e9
        allowed = v_max * dt * VELOCITY_SLACK + TOLERANCE_RAD
        excess = np.abs(np.asarray(q, dtype=float) - np.asarray(q_last, dtype=float)) - allowed
        i = int(np.argmax(excess))
        if excess[i] > 0:
            moved = abs(float(q[i]) - float(q_last[i]))
            return f"joint {i + 1} moved {moved:.3f} rad in {dt * 1e3:.1f} ms (at most {allowed[i]:.3f} rad possible)"
        return None

    def event(self, now_s: float, why: str) -> None:
        """An inconsistent state (an impossible jump, a stamp out of order) arrived at ``now_s``."""
        self._events.append(now_s)
        while self._events and now_s - self._events[0] > self.window_s:
            self._events.popleft()
        if self._tripped_s is not None:
            self._tripped_s = now_s
        elif len(self._events) >= self.trip_events:
            self._tripped_s = now_s
            self.trips += 1
            self.reason = (
                f"a second publisher on arm/joint_state: {len(self._events)} inconsistent states within "
                f"{self.window_s:g} s (last: {why}); no robot state is trusted until {self.hold_s:g} s pass without one"
            )

    def fault(self, now_s: float) -> str | None:
        """The reason while the fault holds, else None."""
        if self._tripped_s is None:
            return None
        if now_s - self._tripped_s > self.hold_s:
            self._tripped_s = None
            self._events.clear()
            return None
        return self.reason
