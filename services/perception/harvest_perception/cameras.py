"""One perception service, many cameras: which cameras, one newest-frame slot per camera, served in turn.

An edge box serves the cameras of several robots (docs/fleet.md). ``camera_ids`` names them:

- ``wrist``: that camera of the service's own robot (``robot_id``);
- ``panda1/wrist``: a camera of another robot;
- a key expression such as ``harvest/*/camera/*/rgbd`` (``*`` for a whole robot id or camera id chunk): every
  camera that matches, found as its frames arrive, at most ``max_cameras`` of them.

Each camera has one slot holding its newest frame (:class:`CameraSlots`): a newer frame replaces the one waiting
(counted ``superseded`` for that camera), so nothing queues and a camera that floods only supersedes its own
frames. The worker takes the cameras in turn (round-robin over those with a frame waiting): with N cameras
waiting, each gets one frame in N, however fast it sends. Masks go to the key of the robot whose camera it was.

Bad input is refused at start: a camera id that breaks the key rules (empty, ``/`` in an id, ``**``, ``$``,
``?``, ``#``, white space), the same camera named twice, or (service.py) a camera already claimed by another
perception service (:func:`claim_conflicts`).

Pure: no Zenoh; the service wires it (harvest_perception/multicam.py).
"""

from __future__ import annotations

import re
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

T = TypeVar("T")

ROOT = "harvest"
# A key chunk a robot or camera id may be: letters, digits, '_', '-', '.' (no '/', no wildcards, no '$?#@').
ID_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")
DEFAULT_MAX_CAMERAS = 16
LATENCY_WINDOW = 100  # per camera: the last this many frames' latencies


class CameraIdError(ValueError):
    """A camera entry that breaks the key rules; the message names it."""


@dataclass(frozen=True, order=True)
class CameraRef:
    """A concrete camera, or (``robot`` / ``camera`` ``*``) a pattern of them."""

    robot: str
    camera: str

    @property
    def name(self) -> str:
        return f"{self.robot}/{self.camera}"

    @property
    def is_pattern(self) -> bool:
        return "*" in (self.robot, self.camera)

    @property
    def frames_key(self) -> str:
        return f"{ROOT}/{self.robot}/camera/{self.camera}/rgbd"

    @property
    def masks_key(self) -> str:
        return f"{ROOT}/{self.robot}/perception/masks"

    @property
    def claim_key(self) -> str:
        """The key this service's claim on the camera (a liveliness token) is declared under, before its
        identity chunks (see multicam.py)."""
        return f"{ROOT}/{self.robot}/camera/{self.camera}/claim"

    def matches(self, other: CameraRef) -> bool:
        """Whether this camera (or pattern) and ``other`` can name the same camera."""
        return all(a == b or "*" in (a, b) for a, b in ((self.robot, other.robot), (self.camera, other.camera)))


def _check_id(value: str, what: str, entry: str, wildcard: bool) -> str:
    if wildcard and value == "*":
        return value
    if not ID_RE.match(value or ""):
        raise CameraIdError(
            f"'{entry}': {what} '{value}' is not a key chunk (letters, digits, '_', '-', '.'"
            + (", or '*' for any" if wildcard else "")
            + ")"
        )
    return value


def parse_camera(entry: str, own_robot: str) -> CameraRef:
    """One ``camera_ids`` entry: ``CAMERA``, ``ROBOT/CAMERA`` or ``harvest/ROBOT/camera/CAMERA/rgbd`` (``*``
    chunks allowed in the last form only)."""
    if not isinstance(entry, str) or not entry:
        raise CameraIdError("an empty camera id")
    parts = entry.split("/")
    if len(parts) == 1:
        return CameraRef(own_robot, _check_id(parts[0], "camera id", entry, wildcard=False))
    if len(parts) == 2:
        return CameraRef(
            _check_id(parts[0], "robot id", entry, wildcard=False),
            _check_id(parts[1], "camera id", entry, wildcard=False),
        )
    if len(parts) == 5 and parts[0] == ROOT and parts[2] == "camera" and parts[4] == "rgbd":
        return CameraRef(
            _check_id(parts[1], "robot id", entry, wildcard=True),
            _check_id(parts[3], "camera id", entry, wildcard=True),
        )
    raise CameraIdError(
        f"'{entry}' is not CAMERA, ROBOT/CAMERA or a key expression harvest/ROBOT/camera/CAMERA/rgbd "
        "(ROBOT and CAMERA ids or '*')"
    )


def parse_cameras(entries: Iterable[str], own_robot: str) -> list[CameraRef]:
    """Every entry parsed; the same camera (or two overlapping patterns) named twice is refused."""
    refs: list[CameraRef] = []
    for entry in entries:
        ref = parse_camera(entry, own_robot)
        for seen in refs:
            if seen.matches(ref):
                raise CameraIdError(f"'{entry}' names {ref.name}, which {seen.name} already covers")
        refs.append(ref)
    if not refs:
        raise CameraIdError("no camera given")
    return refs


def camera_of_key(key: str) -> CameraRef | None:
    """The concrete camera a frame's key ``harvest/R/camera/C/rgbd`` names (None: not such a key)."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != ROOT or parts[2] != "camera" or parts[4] != "rgbd":
        return None
    if not (ID_RE.match(parts[1]) and ID_RE.match(parts[3])):
        return None
    return CameraRef(parts[1], parts[3])


def claim_conflicts(mine: list[CameraRef], claimed: Iterable[tuple[CameraRef, str]]) -> str | None:
    """Why this service may not start (None: it may): ``claimed`` is (camera or pattern, who) of every other
    perception service's claims."""
    clashes = [f"{m.name} (claimed by {who} as {c.name})" for m in mine for c, who in claimed if m.matches(c)]
    if not clashes:
        return None
    return (
        "another perception service already serves "
        + "; ".join(clashes)
        + ": two services on one camera would publish two mask streams for it. Stop the other, or give this "
        "one other camera_ids"
    )


@dataclass
class CameraStats:
    received: int = 0
    superseded: int = 0
    processed: int = 0
    refused: int = 0
    latency_ms: deque[float] = field(default_factory=lambda: deque(maxlen=LATENCY_WINDOW))
    first_s: float | None = None  # first frame's arrival (for the rate)
    last_s: float | None = None

    def percentile(self, q: float) -> float | None:
        if not self.latency_ms:
            return None
        ordered = sorted(self.latency_ms)
        return ordered[min(len(ordered) - 1, int(round(q / 100 * (len(ordered) - 1))))]

    def summary(self) -> str:
        """``masks 120, superseded 30, latency p50 81 ms p99 150 ms``."""
        lat = ""
        if self.latency_ms:
            lat = f", latency p50 {self.percentile(50):.0f} ms p99 {self.percentile(99):.0f} ms"
        return f"frames {self.received}, masks {self.processed}, superseded {self.superseded}" + lat


class CameraSlots(Generic[T]):
    """The newest frame of each camera, taken in turn (round-robin over the cameras with a frame waiting).

    ``allowed``: the cameras (or patterns) accepted; a frame of another is refused (``put`` returns False). At
    most ``max_cameras`` distinct cameras: a flood of new camera ids cannot grow the store. ``on_superseded``
    is called (outside the lock) with the camera whose waiting frame a newer one replaced.
    """

    def __init__(
        self,
        allowed: list[CameraRef],
        max_cameras: int = DEFAULT_MAX_CAMERAS,
        on_superseded: Callable[[CameraRef], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if max_cameras < 1:
            raise ValueError("max_cameras must be >= 1")
        self.allowed = list(allowed)
        self.max_cameras = max_cameras
        self._on_superseded = on_superseded
        self._clock = clock
        self._order: list[CameraRef] = [c for c in allowed if not c.is_pattern]  # serving order (first seen)
        self._slots: dict[CameraRef, tuple[T, float]] = {}
        self.stats: dict[CameraRef, CameraStats] = {c: CameraStats() for c in self._order}
        self._cursor = -1  # index in _order of the camera served last
        self._cond = threading.Condition()
        self._closed = False

    @property
    def cameras(self) -> list[CameraRef]:
        with self._cond:
            return list(self._order)

    def accepts(self, cam: CameraRef) -> bool:
        return any(a.matches(cam) for a in self.allowed)

    def put(self, cam: CameraRef, item: T) -> bool:
        """Keep ``item`` as ``cam``'s newest frame; False when the camera is not served here."""
        superseded = False
        with self._cond:
            if cam not in self.stats:
                if cam.is_pattern or not self.accepts(cam) or len(self._order) >= self.max_cameras:
                    return False
                self._order.append(cam)
                self.stats[cam] = CameraStats()
            st = self.stats[cam]
            now = self._clock()
            st.received += 1
            st.first_s = now if st.first_s is None else st.first_s
            st.last_s = now
            if cam in self._slots:
                st.superseded += 1
                superseded = True
            self._slots[cam] = (item, now)
            self._cond.notify()
        if superseded and self._on_superseded is not None:
            self._on_superseded(cam)
        return True

    def _next(self) -> CameraRef | None:
        n = len(self._order)
        for step in range(1, n + 1):
            cam = self._order[(self._cursor + step) % n]
            if cam in self._slots:
                self._cursor = (self._cursor + step) % n
                return cam
        return None

    def take(self, timeout: float) -> tuple[CameraRef, T, float] | None:
        """The next camera's newest frame, with how long it waited (s); None after ``timeout`` or close."""
        with self._cond:
            if not self._slots and not self._closed:
                self._cond.wait_for(lambda: self._slots or self._closed, timeout=timeout)
            cam = self._next()
            if cam is None:
                return None
            item, arrived = self._slots.pop(cam)
            return cam, item, self._clock() - arrived

    def done(self, cam: CameraRef, latency_ms: float) -> None:
        """A frame of ``cam`` was processed (its masks published) ``latency_ms`` after it arrived."""
        with self._cond:
            st = self.stats[cam]
            st.processed += 1
            st.latency_ms.append(latency_ms)

    def waiting(self) -> int:
        with self._cond:
            return len(self._slots)

    def summary(self) -> dict[str, str]:
        """Per camera, for health info: ``camera:<robot>/<camera>`` -> its counters and latency."""
        with self._cond:
            return {f"camera:{c.name}": self.stats[c].summary() for c in self._order}

    def fairness(self) -> float | None:
        """The fewest masks of a camera over the most (1.0: all alike; None: nothing processed yet)."""
        with self._cond:
            done = [self.stats[c].processed for c in self._order]
        if not done or max(done) == 0:
            return None
        return min(done) / max(done)

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


def latency_summary(values: Iterable[float]) -> tuple[float, float]:
    """(p50, p99) of ``values`` (ms)."""
    v = sorted(values)
    if not v:
        return (float("nan"), float("nan"))
    return statistics.median(v), v[min(len(v) - 1, int(round(0.99 * (len(v) - 1))))]
