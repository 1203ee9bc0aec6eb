"""How far the camera's stamps are from the robot clock, measured where both arrive: the localiser.

The robot clock "now" is estimated from the newest joint state: its stamp plus the local monotonic time
since it arrived (joint states come at >= 100 Hz, so the estimate is fresh to ~10 ms plus transport). For
each frame, ``apparent = frame stamp - robot now at arrival`` is the clock offset minus the frame's
capture-to-arrival latency. Its median over recent frames is reported (``clock_offset_ms`` on the health
queryable). A frame stamped after the robot's present (apparent > the joint window) can only come from a
clock that runs ahead; one older than ``MAX_LATENCY_S`` from a clock that lags, or from a slow pipeline (a
loaded machine queues frames for a second or so; on one machine there is one clock). Only when even the quickest
frame of the window is ``CLOCK_LAG_S`` late, which load does not do, is the camera's clock said to lag
(docs/conventions.md); between the two the frames are "late": the offset is on the health, with no warning.
"""

from __future__ import annotations

import statistics
import threading
import time
from collections import deque
from collections.abc import Callable

MAX_LATENCY_S = 0.5  # capture to arrival: RealSense ~35-70 ms, the simulator a few ms
STALE_JOINTS_S = 1.0  # no joint state for this long: no estimate of the robot clock
# Every frame of the window at least this late: a clock that lags (load delays some frames, never all by 2 s)
CLOCK_LAG_S = 2.0


class ClockMonitor:
    def __init__(self, window: int = 50, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._offsets: deque[int] = deque(maxlen=window)
        self._joint: tuple[int, float] | None = None  # (newest stamp, local arrival time)
        self._lock = threading.Lock()

    def reset(self) -> None:
        """Forget the robot clock and the offsets measured on it (the robot clock restarted)."""
        with self._lock:
            self._joint = None
            self._offsets.clear()

    def on_joint_state(self, stamp_ns: int) -> None:
        with self._lock:
            if self._joint is None or stamp_ns >= self._joint[0]:
                self._joint = (stamp_ns, self._clock())

    def on_frame(self, stamp_ns: int) -> None:
        with self._lock:
            if self._joint is None:
                return
            stamp, arrived = self._joint
            age = self._clock() - arrived
            if age > STALE_JOINTS_S:
                return
            self._offsets.append(int(stamp_ns - (stamp + age * 1e9)))

    @property
    def offset_ns(self) -> int | None:
        """Median apparent offset of recent frames (positive: frames stamped ahead of the robot clock)."""
        with self._lock:
            return int(statistics.median(self._offsets)) if self._offsets else None

    def verdict(self, ahead_tolerance_s: float) -> tuple[str, str]:
        """(state, sentence): state "unknown" (no estimate yet), "ok", "ahead" or "behind"; the sentence (for
        the log and the health info) is empty when the clocks agree as far as can be told."""
        off = self.offset_ns
        if off is None:
            return "unknown", ""
        if off > ahead_tolerance_s * 1e9:
            return "ahead", (
                f"frames are stamped {off / 1e6:.1f} ms ahead of the robot clock (joint states): the camera "
                "machine's clock runs ahead; synchronise it (chrony/PTP, docs/conventions.md)"
            )
        if off < -MAX_LATENCY_S * 1e9:
            with self._lock:
                quickest = max(self._offsets)
            if quickest >= -CLOCK_LAG_S * 1e9:  # some frames came quickly: latency, not the clock
                return "late", ""
            return "behind", (
                f"frames arrive {-off / 1e6:.1f} ms after their stamps on the robot clock: the camera machine's "
                "clock lags (or the stream is stalled); synchronise it (chrony/PTP, docs/conventions.md)"
            )
        return "ok", ""
