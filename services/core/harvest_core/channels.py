"""Bounded receive channels with timeouts.

Zenoh's own handlers block in ``recv()`` with no timeout; ours always take one, so a service loop can notice
a stop request. ``LatestChannel`` keeps the newest items (camera frames: a slow consumer processes the newest
and the superseded ones are counted); ``FifoChannel`` keeps order (commands, results) up to a bound.
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")


class _BoundedChannel(Generic[T]):
    def __init__(self, capacity: int, on_drop: Callable[[str], None] | None = None) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._items: deque[T] = deque()
        self._cond = threading.Condition()
        self._on_drop = on_drop
        self._closed = False

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def _dropped(self, reason: str) -> None:
        if self._on_drop is not None:
            self._on_drop(reason)

    def get(self, timeout: float) -> T | None:
        """The next item, or None when nothing arrived within ``timeout`` seconds (or the channel closed)."""
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait_for(lambda: self._items or self._closed, timeout=timeout)
            if self._items:
                return self._items.popleft()
            return None

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class LatestChannel(_BoundedChannel[T]):
    """Keeps the newest ``capacity`` items; an older one is dropped (reason ``superseded``)."""

    def __init__(self, capacity: int = 1, on_drop: Callable[[str], None] | None = None) -> None:
        super().__init__(capacity, on_drop)

    def put(self, item: T) -> None:
        dropped = False
        with self._cond:
            if len(self._items) >= self.capacity:
                self._items.popleft()
                dropped = True
            self._items.append(item)
            self._cond.notify()
        if dropped:
            self._dropped("superseded")


class FifoChannel(_BoundedChannel[T]):
    """First in, first out up to ``capacity``; when full the new item is refused (reason ``queue_full``)."""

    def __init__(self, capacity: int = 256, on_drop: Callable[[str], None] | None = None) -> None:
        super().__init__(capacity, on_drop)

    def put(self, item: T) -> bool:
        with self._cond:
            if len(self._items) >= self.capacity:
                full = True
            else:
                full = False
                self._items.append(item)
                self._cond.notify()
        if full:
            self._dropped("queue_full")
        return not full


class KeyedLatestChannel(Generic[T]):
    """The newest ``capacity`` items per key, served in arrival order across keys: a fast stream (joint states at
    100 Hz) supersedes only its own older items, never a slow one's (camera frames). A superseded item calls
    ``on_drop(key)``."""

    def __init__(self, capacity: int = 1, on_drop: Callable[[str], None] | None = None) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._items: deque[tuple[int, str, T]] = deque()  # (arrival number, key, item), oldest first
        self._per_key: dict[str, int] = {}
        self._n = 0
        self._cond = threading.Condition()
        self._on_drop = on_drop
        self._closed = False

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def put(self, key: str, item: T) -> None:
        dropped = False
        with self._cond:
            if self._per_key.get(key, 0) >= self.capacity:
                for i, (_, k, _) in enumerate(self._items):  # this key's oldest
                    if k == key:
                        del self._items[i]
                        self._per_key[key] -= 1
                        dropped = True
                        break
            self._n += 1
            self._items.append((self._n, key, item))
            self._per_key[key] = self._per_key.get(key, 0) + 1
            self._cond.notify()
        if dropped and self._on_drop is not None:
            self._on_drop(key)

    def get(self, timeout: float) -> T | None:
        with self._cond:
            if not self._items and not self._closed:
                self._cond.wait_for(lambda: self._items or self._closed, timeout=timeout)
            if not self._items:
                return None
            _, key, item = self._items.popleft()
            self._per_key[key] -= 1
            return item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()
