"""The fruit map: every fruit the harvester has seen in a run, in the robot base frame.

Pure (numpy). An observation is one localiser target (its fruit centre when the localiser estimated one, else
its picking point). An observation within ``merge_radius_m`` of a fruit already in the map is that fruit seen
again, from another view or after the arm moved: its estimate becomes the weighted mean of its observations, each
weighted as bringup's fusion weighs views (quality x sqrt(1 - occlusion): a view that sees more of the fruit
fits its sphere to more of its surface). A fruit that was picked or failed stays in the map with its status, so
a later observation of it is recognised and never tried again (run-tree's retry policy: the radius of a failed
aim is not retried). The next fruit is the least occluded pending one (unknown occlusion last), then the
highest quality.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class Status(Enum):
    PENDING = "pending"
    PICKED = "picked"
    FAILED = "failed"
    SKIPPED = "skipped"


@dataclass(frozen=True)
class Observation:
    centre_m: np.ndarray  # base frame
    radius_m: float  # 0 unknown
    occlusion: float | None  # 0..1, None unknown
    quality: float
    score: float = 1.0
    view: int = 0  # which view of the run saw it
    stamp_ns: int = 0  # robot clock of its frame

    @property
    def weight(self) -> float:
        occ = 0.5 if self.occlusion is None or not 0.0 <= self.occlusion <= 1.0 else self.occlusion
        return max(float(self.quality), 1e-6) * math.sqrt(max(1.0 - occ, 1e-6))


@dataclass
class Fruit:
    fruit_id: int
    observations: list[Observation] = field(default_factory=list)
    status: Status = Status.PENDING
    attempts: int = 0
    transient: int = 0  # failed attempts that did not count against the fruit (FruitMap.record_attempt)
    failure: int = 0  # harvest.v1 FailureReason of the last failed attempt
    detail: str = ""

    @property
    def centre_m(self) -> np.ndarray:
        w = np.array([o.weight for o in self.observations])
        c = np.array([o.centre_m for o in self.observations], dtype=float)
        return (c * w[:, None]).sum(axis=0) / w.sum()

    @property
    def radius_m(self) -> float:
        known = [(o.radius_m, o.weight) for o in self.observations if o.radius_m > 0]
        if not known:
            return 0.0
        return float(sum(r * w for r, w in known) / sum(w for _, w in known))

    @property
    def occlusion(self) -> float | None:
        """The least occluded view's estimate: how well the fruit can be seen (None if no view estimated it)."""
        known = [o.occlusion for o in self.observations if o.occlusion is not None and 0.0 <= o.occlusion <= 1.0]
        return min(known) if known else None

    @property
    def quality(self) -> float:
        return max(o.quality for o in self.observations)

    @property
    def views(self) -> int:
        return len({o.view for o in self.observations})

    @property
    def newest_stamp_ns(self) -> int:
        return max(o.stamp_ns for o in self.observations)

    def order_key(self) -> tuple[float, float, int]:
        occ = self.occlusion
        return (round(occ if occ is not None else 1.0, 1), -self.quality, self.fruit_id)


class FruitMap:
    def __init__(self, merge_radius_m: float = 0.03, max_attempts: int = 1, max_transient: int = 2) -> None:
        if not merge_radius_m > 0:
            raise ValueError("merge_radius_m must be > 0")
        self.merge_radius_m = merge_radius_m
        self.max_attempts = max_attempts
        self.max_transient = max_transient
        self.fruits: dict[int, Fruit] = {}
        self._next_id = 1

    def __len__(self) -> int:
        return len(self.fruits)

    def nearest(self, centre_m: np.ndarray) -> tuple[Fruit | None, float]:
        best, best_d = None, math.inf
        for f in self.fruits.values():
            d = float(np.linalg.norm(f.centre_m - centre_m))
            if d < best_d:
                best, best_d = f, d
        return best, best_d

    def add(self, obs: Observation) -> Fruit:
        """Merge ``obs`` into the fruit it is (nearest within the radius), or a new pending fruit."""
        if not np.all(np.isfinite(obs.centre_m)):
            raise ValueError("observation centre is not finite")
        f, d = self.nearest(obs.centre_m)
        if f is None or d > self.merge_radius_m:
            f = Fruit(self._next_id)
            self.fruits[f.fruit_id] = f
            self._next_id += 1
        f.observations.append(obs)
        return f

    def add_view(self, observations: Iterable[Observation]) -> list[Fruit]:
        """Merge one view's observations; the fruits they are, one each (two targets of one view on one fruit:
        the fruit once)."""
        seen: list[Fruit] = []
        for obs in observations:
            f = self.add(obs)
            if f not in seen:
                seen.append(f)
        return seen

    def pending(self, among: Iterable[Fruit] | None = None) -> list[Fruit]:
        """Pending fruits (of ``among`` when given), best first."""
        pool = self.fruits.values() if among is None else among
        return sorted((f for f in pool if f.status is Status.PENDING), key=Fruit.order_key)

    def record_attempt(
        self, fruit_id: int, succeeded: bool, failure: int = 0, detail: str = "", transient: bool = False
    ) -> Fruit:
        """One pick attempt's outcome. A ``transient`` failure (the arm's state, not the fruit: no fresh robot
        state, busy, a target gone stale on the way) leaves the fruit pending, ``max_transient`` times at most."""
        f = self.fruits[fruit_id]
        f.attempts += 1
        if succeeded:
            f.status, f.failure, f.detail = Status.PICKED, 0, ""
            return f
        f.failure, f.detail = failure, detail
        if transient and f.transient < self.max_transient:
            f.transient += 1
        elif f.attempts - f.transient >= self.max_attempts:
            f.status = Status.FAILED
        return f

    def skip_pending(self, detail: str) -> int:
        n = 0
        for f in self.fruits.values():
            if f.status is Status.PENDING:
                f.status, f.detail = Status.SKIPPED, detail
                n += 1
        return n

    def count(self, status: Status) -> int:
        return sum(1 for f in self.fruits.values() if f.status is status)
