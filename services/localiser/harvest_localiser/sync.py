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
import time
from collections import OrderedDict
from collections.abc import Callable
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


class Pool(Enum):
    """Where a camera's frame is kept: the size its masks refer to (or any size before a mask told), or another."""

    MAIN = "main"
    OTHER = "other"


class _TokenBucket:
    """At most ``rate_hz`` admissions a second on average, bursts up to ``burst``."""

    def __init__(self, rate_hz: float, burst: float, now: float) -> None:
        self.rate_hz, self.burst = rate_hz, burst
        self.tokens, self.t = burst, now

    def take(self, now: float) -> bool:
        self.tokens = min(self.burst, self.tokens + max(0.0, now - self.t) * self.rate_hz)
        self.t = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


class _Camera(Generic[F]):
    def __init__(self) -> None:
        self.pools: dict[Pool, OrderedDict[tuple[int, int], tuple[tuple[int, int] | None, F]]] = {
            Pool.MAIN: OrderedDict(),
            Pool.OTHER: OrderedDict(),
        }
        self.buckets: dict[Pool, _TokenBucket] = {}
        self.newest: tuple[int, int] | None = None  # (seq, stamp_ns) of the newest frame of the main pool
        self.size: tuple[int, int] | None = None  # (width, height) the masks of this camera refer to


class FrameCache(Generic[F]):
    """The ``capacity`` most recent frames **of each camera**, keyed by (camera_id, seq, stamp_ns).

    Per camera, so that a busy (or hostile) camera id can never evict another camera's frames; at most
    ``max_cameras`` cameras are tracked and frames of further ones are refused (``put`` returns False).

    Within a camera, frames of the size its masks refer to (:meth:`expect`, from each mask message's image size)
    are kept apart from frames of any other size: ``capacity`` for the first, ``other_capacity`` for the rest. A
    flood of frames of another size on the camera's own key (2 x 2 pixels, new seqs) then only evicts its own
    kind, never the frames the masks come for. Before any mask told the size, every frame is in the main pool.
    ``max_rate_hz`` bounds, per camera and pool, how many frames a second are admitted at all (:meth:`admit`,
    before the frame is copied). A frame is keyed by its stamp as well as its seq, so a forged frame that reuses
    a real frame's seq cannot replace it.
    """

    def __init__(
        self,
        capacity: int,
        max_cameras: int = 8,
        other_capacity: int = 4,
        max_rate_hz: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        if max_cameras < 1:
            raise ValueError("max_cameras must be >= 1")
        if other_capacity < 1:
            raise ValueError("other_capacity must be >= 1")
        if max_rate_hz is not None and not max_rate_hz > 0:
            raise ValueError("max_rate_hz must be > 0")
        self.capacity = capacity
        self.other_capacity = other_capacity
        self.max_cameras = max_cameras
        self.max_rate_hz = max_rate_hz
        self._clock = clock
        self._cameras: dict[str, _Camera[F]] = {}
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return sum(len(p) for c in self._cameras.values() for p in c.pools.values())

    def _camera(self, camera_id: str) -> _Camera[F] | None:
        cam = self._cameras.get(camera_id)
        if cam is None and len(self._cameras) < self.max_cameras:
            cam = self._cameras[camera_id] = _Camera()
        return cam

    def expect(self, camera_id: str, size: tuple[int, int]) -> None:
        """The (width, height) of the frames this camera's masks refer to; frames of other sizes move aside."""
        with self._lock:
            cam = self._cameras.get(camera_id)  # masks never open a camera: their camera ids cannot fill the cache
            if cam is None or cam.size == size:
                return
            cam.size = size
            main, other = cam.pools[Pool.MAIN], cam.pools[Pool.OTHER]
            for key in [k for k, (s, _) in main.items() if s is not None and s != size]:
                other[key] = main.pop(key)
            for key in [k for k, (s, _) in other.items() if s == size]:
                main[key] = other.pop(key)
            for pool, cap in ((main, self.capacity), (other, self.other_capacity)):
                while len(pool) > cap:
                    pool.popitem(last=False)

    def expected_size(self, camera_id: str) -> tuple[int, int] | None:
        with self._lock:
            cam = self._cameras.get(camera_id)
            return cam.size if cam is not None else None

    def admit_other_size(self, camera_id: str, size: tuple[int, int]) -> tuple[bool, str | None]:
        """(whether a frame of this size is kept apart, why it is refused): the rate bound of the other sizes'
        pool, taken at once, for the flood's cheapest refusal; (False, None) for a frame of the masks' size."""
        with self._lock:
            cam = self._cameras.get(camera_id)
            if cam is None or self._pool(cam, size) is Pool.MAIN:
                return False, None
        return True, self.admit(camera_id, size)

    def _pool(self, cam: _Camera[F], size: tuple[int, int] | None) -> Pool:
        return Pool.OTHER if cam.size is not None and size is not None and size != cam.size else Pool.MAIN

    def admit(self, camera_id: str, size: tuple[int, int] | None = None) -> str | None:
        """None when a frame of this camera and size may be cached now (it takes its place in the rate bound),
        else why not: ``too_many_cameras`` or ``rate_limited``. Cheap: called before the frame is copied."""
        with self._lock:
            cam = self._camera(camera_id)
            if cam is None:
                return "too_many_cameras"
            if self.max_rate_hz is None:
                return None
            pool = self._pool(cam, size)
            now = self._clock()
            bucket = cam.buckets.get(pool)
            if bucket is None:
                burst = max(1.0, float(self.capacity if pool is Pool.MAIN else self.other_capacity))
                bucket = cam.buckets[pool] = _TokenBucket(self.max_rate_hz, burst, now)
            return None if bucket.take(now) else "rate_limited"

    def put(self, camera_id: str, seq: int, stamp_ns: int, frame: F, size: tuple[int, int] | None = None) -> bool:
        with self._lock:
            cam = self._camera(camera_id)
            if cam is None:
                return False
            pool = self._pool(cam, size)
            frames = cam.pools[pool]
            key = (seq, stamp_ns)
            frames.pop(key, None)
            frames[key] = (size, frame)
            cap = self.capacity if pool is Pool.MAIN else self.other_capacity
            while len(frames) > cap:
                frames.popitem(last=False)
            if pool is Pool.MAIN:
                newest = cam.newest
                # A clock that went back restarts "newest" too, else masks of the new timeline could never WAIT.
                if newest is None or stamp_ns >= newest[1] or stamp_ns < newest[1] - RESTART_GAP_NS:
                    cam.newest = (seq, stamp_ns)
            return True

    def get(self, camera_id: str, seq: int, stamp_ns: int) -> tuple[Lookup, F | None]:
        with self._lock:
            cam = self._cameras.get(camera_id)
            if cam is not None:
                for frames in cam.pools.values():
                    item = frames.get((seq, stamp_ns))
                    if item is not None:
                        return Lookup.FOUND, item[1]
            newest = cam.newest if cam is not None else None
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
