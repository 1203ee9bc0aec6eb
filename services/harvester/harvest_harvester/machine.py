"""The harvester's states, with the names an operator reads, and the transitions between them.

Pure. Every transition carries its reason; the machine refuses one the design does not have (a bug, never an
input), logs each and hands it to a listener (the service publishes progress on it).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from harvest.v1 import harvester_pb2

log = logging.getLogger(__name__)


class State(Enum):
    IDLE = "idle"
    SCANNING = "scanning"
    LOOKING = "looking"
    PICKING = "picking"
    PAUSED = "paused"
    DONE = "done"
    FAULT = "fault"

    @property
    def proto(self) -> harvester_pb2.HarvesterState:
        value: harvester_pb2.HarvesterState = getattr(harvester_pb2, f"HARVESTER_STATE_{self.name}")
        return value


WORKING = frozenset({State.SCANNING, State.LOOKING, State.PICKING})
RUNNING = WORKING | {State.PAUSED}  # a run exists: start is refused, pause/stop accepted
_ALLOWED: dict[State, frozenset[State]] = {
    State.IDLE: frozenset({State.SCANNING}),
    State.DONE: frozenset({State.SCANNING, State.IDLE}),
    State.FAULT: frozenset({State.SCANNING, State.IDLE}),
    State.SCANNING: frozenset({State.LOOKING, State.PICKING, State.PAUSED, State.DONE, State.FAULT, State.IDLE}),
    State.LOOKING: frozenset({State.SCANNING, State.PICKING, State.PAUSED, State.DONE, State.FAULT, State.IDLE}),
    State.PICKING: frozenset({State.SCANNING, State.LOOKING, State.PAUSED, State.DONE, State.FAULT, State.IDLE}),
    State.PAUSED: frozenset(WORKING | {State.FAULT, State.IDLE, State.DONE}),
}


@dataclass(frozen=True)
class Transition:
    source: State
    target: State
    reason: str
    stamp_ns: int


class StateMachine:
    def __init__(self, on_transition: Callable[[Transition], None] | None = None, history: int = 64) -> None:
        self._state = State.IDLE
        self._reason = "started: waiting for a start request"
        self._lock = threading.RLock()
        self.history: deque[Transition] = deque(maxlen=history)
        self.on_transition = on_transition

    @property
    def state(self) -> State:
        return self._state

    @property
    def reason(self) -> str:
        return self._reason

    @property
    def last(self) -> Transition | None:
        return self.history[-1] if self.history else None

    def can(self, target: State) -> bool:
        return target in _ALLOWED[self._state]

    def go(self, target: State, reason: str) -> Transition | None:
        """Move to ``target`` because of ``reason``; None when already there (the reason is updated)."""
        with self._lock:
            if target is self._state:
                if reason != self._reason:
                    self._reason = reason
                    log.info("harvester %s: %s", target.value, reason)
                return None
            if not self.can(target):
                raise ValueError(f"no transition {self._state.value} -> {target.value} ({reason})")
            t = Transition(self._state, target, reason, time.time_ns())
            self._state, self._reason = target, reason
            self.history.append(t)
        log.info("harvester %s -> %s: %s", t.source.value, t.target.value, reason)
        if self.on_transition is not None:
            self.on_transition(t)
        return t
