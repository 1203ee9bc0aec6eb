"""Joining masks with their frame and with the robot's joint state, in bounded memory.

Masks carry the (camera, seq, stamp) of the frame they came from. :class:`FrameCache` keeps the last few
frames (depth and intrinsics only) by (camera, seq) and checks the stamp, so a restarted camera whose seq
begins again at 0 is never joined with an old frame. :class:`JointHistory` keeps recent joint states and
answers the arm configuration at a capture stamp: linear interpolation between the two states that bracket
it, or the nearest one within the window. Both are filled from Zenoh callback threads, hence the locks.

A robot clock that jumps back by more than ``RESTART_GAP_NS`` (a replay played again or looping without
restamping, a restarted simulator) starts a new timeline: the history follows it once ``RESTART_CONFIRM_STATES``
consecutive states agree on it. Before, the new states sorted to the front of the full history and were trimmed
at once, so every mask after the jump was dropped as ``no_joint_state``. A single stale state is still ignored.
"""

from __future__ import annotations

import bisect
import threading
from collections import OrderedDict
from dataclasses import dataclass
from enum import Enum
from typing import Generic, TypeVar

import numpy as np

F = TypeVar("F")

# Far beyond any reordering in transit (milliseconds), far below any clock restart worth following.
RESTART_GAP_NS = 1_000_000_000
RESTART_CONFIRM_STATES = 5


class Lookup(Enum):
    FOUND = "found"
    WAIT = "wait"  # not here yet, may still come (newer than anything received)
    MISSING = "missing"  # will not come: evicted, never received, or outside the window


class FrameCache(Generic[F]):
    """The ``capacity`` most recent frames **of each camera**, keyed by (camera_id, seq), stamp-checked on lookup.

    Per camera, so that a busy (or hostile) camera id can never evict another camera's frames; at most
    ``max_cameras`` cameras are tracked and frames of further ones are refused (``put`` returns False).
    """

    def __init__(self, capacity: int, max_cameras: int = 8) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        if max_cameras < 1:
            raise ValueError("max_cameras must be >= 1")
        self.capacity = capacity
        self.max_cameras = max_cameras
        self._frames: dict[str, OrderedDict[int, tuple[int, F]]] = {}
        self._newest: dict[str, tuple[int, int]] = {}  # camera -> (seq, stamp_ns) of the newest frame
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return sum(len(f) for f in self._frames.values())

    def put(self, camera_id: str, seq: int, stamp_ns: int, frame: F) -> bool:
        with self._lock:
            frames = self._frames.get(camera_id)
            if frames is None:
                if len(self._frames) >= self.max_cameras:
                    return False
                frames = self._frames[camera_id] = OrderedDict()
            frames.pop(seq, None)
            frames[seq] = (stamp_ns, frame)
            while len(frames) > self.capacity:
                frames.popitem(last=False)
            newest = self._newest.get(camera_id)
            # A clock that went back restarts "newest" too, else masks of the new timeline could never WAIT.
            if newest is None or stamp_ns >= newest[1] or stamp_ns < newest[1] - RESTART_GAP_NS:
                self._newest[camera_id] = (seq, stamp_ns)
            return True

    def get(self, camera_id: str, seq: int, stamp_ns: int) -> tuple[Lookup, F | None]:
        with self._lock:
            frames = self._frames.get(camera_id)
            item = frames.get(seq) if frames is not None else None
            if item is not None and item[0] == stamp_ns:
                return Lookup.FOUND, item[1]
            newest = self._newest.get(camera_id)
            if newest is None or stamp_ns > newest[1]:
                return Lookup.WAIT, None
            return Lookup.MISSING, None


@dataclass(frozen=True)
class JointSample:
    q: np.ndarray
    stamp_ns: int  # the stamp asked for
    offset_ns: int  # |stamp - nearest state used|
    interpolated: bool


class JointHistory:
    """Recent (stamp_ns, q) in stamp order; at most ``capacity``."""

    def __init__(self, capacity: int) -> None:
        if capacity < 2:
            raise ValueError("capacity must be >= 2")
        self.capacity = capacity
        self._stamps: list[int] = []
        self._qs: list[np.ndarray] = []
        self._restart_run: list[tuple[int, np.ndarray]] = []  # states on a timeline behind the history's
        self.restarts = 0
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._stamps)

    def add(self, stamp_ns: int, q: np.ndarray) -> bool:
        """Keep a state; True when it confirmed a clock restart (the history now holds only the new timeline)."""
        q = np.asarray(q, dtype=float)
        with self._lock:
            if self._stamps and stamp_ns < self._stamps[-1] - RESTART_GAP_NS:
                return self._on_restart_candidate(stamp_ns, q)
            self._restart_run.clear()  # the current timeline goes on: what went back was stale
            self._insert(stamp_ns, q)
            return False

    def _on_restart_candidate(self, stamp_ns: int, q: np.ndarray) -> bool:
        run = self._restart_run
        if run and stamp_ns <= run[-1][0]:
            run.clear()  # not one consistent timeline
        run.append((stamp_ns, q))
        if len(run) < RESTART_CONFIRM_STATES:
            return False
        self._stamps, self._qs = [s for s, _ in run], [v for _, v in run]
        run.clear()
        self.restarts += 1
        return True

    def _insert(self, stamp_ns: int, q: np.ndarray) -> None:
        if self._stamps and stamp_ns >= self._stamps[-1]:
            i = len(self._stamps)
        else:  # out of order (or a robot clock reset): keep the list sorted
            i = bisect.bisect_right(self._stamps, stamp_ns)
        if i > 0 and self._stamps[i - 1] == stamp_ns:
            self._qs[i - 1] = q
            return
        self._stamps.insert(i, stamp_ns)
        self._qs.insert(i, q)
        if len(self._stamps) > self.capacity:
            del self._stamps[: len(self._stamps) - self.capacity]
            del self._qs[: len(self._qs) - self.capacity]

    @property
    def newest_ns(self) -> int | None:
        """The stamp of the newest joint state: "now" on the robot clock, as far as this history knows."""
        with self._lock:
            return self._stamps[-1] if self._stamps else None

    def clear(self) -> None:
        with self._lock:
            self._stamps.clear()
            self._qs.clear()
            self._restart_run.clear()

    def at(self, stamp_ns: int, window_ns: int, final: bool = False) -> tuple[Lookup, JointSample | None]:
        """The configuration at ``stamp_ns``.

        FOUND when states bracket the stamp within ``window_ns`` on both sides (interpolated), or when the
        nearest state is within the window and either a later state exists or ``final`` is set (the caller
        has waited long enough for one). WAIT while only earlier states exist; MISSING otherwise.
        """
        with self._lock:
            if not self._stamps:
                return (Lookup.MISSING if final else Lookup.WAIT), None
            if self._restart_run and stamp_ns < self._stamps[-1] - RESTART_GAP_NS and not final:
                return Lookup.WAIT, None  # on the timeline a restart run is confirming: its states are coming
            i = bisect.bisect_left(self._stamps, stamp_ns)
            if i < len(self._stamps) and self._stamps[i] == stamp_ns:
                return Lookup.FOUND, JointSample(self._qs[i].copy(), stamp_ns, 0, False)
            before = i - 1 if i > 0 else None
            after = i if i < len(self._stamps) else None
            if before is not None and after is not None:
                s0, s1 = self._stamps[before], self._stamps[after]
                if stamp_ns - s0 <= window_ns and s1 - stamp_ns <= window_ns:
                    a = (stamp_ns - s0) / (s1 - s0)
                    q = (1.0 - a) * self._qs[before] + a * self._qs[after]
                    return Lookup.FOUND, JointSample(q, stamp_ns, int(min(stamp_ns - s0, s1 - stamp_ns)), True)
            candidates = [j for j in (before, after) if j is not None]
            j = min(candidates, key=lambda k: abs(self._stamps[k] - stamp_ns))
            offset = abs(self._stamps[j] - stamp_ns)
            if after is None and not final:
                return Lookup.WAIT, None
            if offset <= window_ns:
                return Lookup.FOUND, JointSample(self._qs[j].copy(), stamp_ns, int(offset), False)
            return Lookup.MISSING, None
