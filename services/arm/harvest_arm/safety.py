"""Safety pieces outside the joint limits: the workspace box and the e-stop latch.

The e-stop latch is set from any thread (a command, the terminal key, the serial gripper's ``ESTOP`` line);
the control loop polls it on every robot state (once per control period) and halts the robot at once.
It stays latched until :meth:`EStopLatch.reset`.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harvest_arm.errors import WorkspaceViolation

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned box in the base frame; targets and every commanded TCP position must lie inside."""

    low: np.ndarray
    high: np.ndarray

    @classmethod
    def from_bounds(cls, low, high) -> WorkspaceBox:
        return cls(np.asarray(low, dtype=float), np.asarray(high, dtype=float))

    def contains(self, p) -> bool:
        p = np.asarray(p, dtype=float)
        return bool(np.all(np.isfinite(p)) and np.all(p >= self.low) and np.all(p <= self.high))

    def check(self, p, what: str) -> None:
        if not self.contains(p):
            p = np.asarray(p, dtype=float)
            raise WorkspaceViolation(
                f"{what} {np.round(p, 3).tolist()} outside the workspace box "
                f"{np.round(self.low, 3).tolist()} .. {np.round(self.high, 3).tolist()}"
            )


class EStopLatch:
    """Thread-safe latched emergency stop with optional listeners (e.g. to stop the robot immediately)."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self._lock = threading.Lock()
        self.reason = ""
        self._listeners: list[Callable[[str], None]] = []

    def add_listener(self, fn: Callable[[str], None]) -> None:
        self._listeners.append(fn)

    def trigger(self, reason: str) -> bool:
        """Latch (True: it was not latched before; the listeners ran)."""
        with self._lock:
            first = not self._event.is_set()
            if first:
                self.reason = reason
                self._event.set()
        if first:
            log.warning("E-STOP: %s", reason)
            for fn in self._listeners:
                try:
                    fn(reason)
                except Exception:  # a listener failing must not stop the others
                    log.exception("e-stop listener failed")
        return first

    def reset(self) -> None:
        with self._lock:
            self._event.clear()
            self.reason = ""
        log.info("e-stop reset")

    @property
    def active(self) -> bool:
        return self._event.is_set()
