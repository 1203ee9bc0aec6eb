"""Target selection: the best fresh target, on the robot clock.

A target set is stale when ``now_ns - stamp_ns > ttl_ns``, where ``now_ns`` is the latest robot-state stamp
(docs/conventions.md: stamps are only compared with stamps of the same robot). Targets come ordered best
first (``harvest.v1.PickingTargets``); the first one inside the workspace box is taken.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harvest.v1 import targets_pb2
from harvest_arm.errors import NoTarget, StaleTarget
from harvest_arm.safety import WorkspaceBox
from harvest_core.transforms import vec3 as _vec


@dataclass(frozen=True)
class Target:
    position_m: np.ndarray  # base frame
    stamp_ns: int  # robot clock of the source frame
    ttl_ns: int
    instance_id: int = 0
    source: str = "targets"  # "targets" stream or "command"

    def age_ns(self, now_ns: int) -> int:
        return int(now_ns) - int(self.stamp_ns)

    def is_stale(self, now_ns: int) -> bool:
        return self.age_ns(now_ns) > self.ttl_ns

    def check_fresh(self, now_ns: int, future_tolerance_ns: int | None = None) -> None:
        """Raise StaleTarget when older than the TTL, or stamped further ahead of the robot clock than the
        tolerance (a negative age is not "fresh": it is a clock that cannot be trusted)."""
        if future_tolerance_ns is not None and -self.age_ns(now_ns) > future_tolerance_ns:
            raise StaleTarget(
                f"target {self.instance_id} is stamped {-self.age_ns(now_ns) / 1e9:.3f} s in the future of the "
                f"robot clock (tolerance {future_tolerance_ns / 1e9:.3f} s)"
            )
        if self.is_stale(now_ns):
            raise StaleTarget(
                f"target {self.instance_id} is {self.age_ns(now_ns) / 1e9:.3f} s old on the robot "
                f"clock, TTL {self.ttl_ns / 1e9:.3f} s"
            )


UNKNOWN_OCCLUSION = -1.0  # harvest.v1: occlusion_estimate -1 = unknown


def target_problem(t: targets_pb2.PickingTarget, max_radius_m: float) -> tuple[str, str] | None:
    """(counter reason, detail) when a target carries a value out of its range, else None: a radius below 0,
    above ``max_radius_m`` or not finite (0 is the contract's "unknown"), an occlusion outside [0, 1] (-1 is
    "unknown"), a score outside [0, 1], a picking point that is not finite."""
    r = t.fruit_radius_m
    if not (math.isfinite(r) and 0.0 <= r <= max_radius_m):
        return "bad_radius", f"target {t.instance_id}: fruit radius {r} m outside [0, {max_radius_m}] (0 = unknown)"
    occ = t.occlusion_estimate
    if not (math.isfinite(occ) and (0.0 <= occ <= 1.0 or occ == UNKNOWN_OCCLUSION)):
        return "bad_occlusion", f"target {t.instance_id}: occlusion {occ} outside [0, 1] (-1 = unknown)"
    if not (math.isfinite(t.score) and 0.0 <= t.score <= 1.0):
        return "bad_score", f"target {t.instance_id}: score {t.score} outside [0, 1]"
    p = t.point_base_m
    if not all(math.isfinite(v) for v in (p.x, p.y, p.z)):
        return "bad_point", f"target {t.instance_id}: picking point not finite"
    return None


def targets_problem(msg: targets_pb2.PickingTargets, max_radius_m: float) -> tuple[str, str] | None:
    """The first :func:`target_problem` of a set: a set holding one impossible target is not trusted."""
    for t in msg.targets:
        if (found := target_problem(t, max_radius_m)) is not None:
            return found
    return None


def aim_point(t: targets_pb2.PickingTarget, approach_axis: np.ndarray | None = None) -> np.ndarray:
    """Where the approach aims: the fruit's front point along the approach axis when the target carries a
    centre estimate and radius (centre - r * axis), else its picking point (docs/conventions.md).

    The picking point is the front surface along the camera ray; the camera sits above the fingers and sees a
    fruit off its axis obliquely, so that point lies up to ~r * sin(angle) (15-20 mm) beside the fingers' line.
    """
    if approach_axis is not None and t.fruit_radius_m > 0 and t.HasField("centre_base_m"):
        axis = np.asarray(approach_axis, dtype=float)
        return _vec(t.centre_base_m) - t.fruit_radius_m * axis / np.linalg.norm(axis)
    return _vec(t.point_base_m)


def from_proto(
    t: targets_pb2.PickingTarget, stamp_ns: int, ttl_ns: int, source: str, approach_axis: np.ndarray | None = None
) -> Target:
    return Target(aim_point(t, approach_axis), int(stamp_ns), int(ttl_ns), int(t.instance_id), source)


def best_fresh_target(
    msg: targets_pb2.PickingTargets | None,
    now_ns: int,
    workspace: WorkspaceBox,
    default_ttl_ns: int,
    reachable: Callable[[np.ndarray], bool] | None = None,
    approach_axis: np.ndarray | None = None,
    future_tolerance_ns: int | None = None,
    max_ttl_ns: int | None = None,
) -> Target:
    """The first target of ``msg`` inside the workspace (and ``reachable``, when given: a false detection far
    behind the tree must not hide a good fruit after it), if the set is fresh. Raises NoTarget / StaleTarget."""
    if msg is None or not msg.targets:
        raise NoTarget("no targets received")
    ttl = int(msg.ttl_ns) or default_ttl_ns
    if max_ttl_ns is not None:
        ttl = min(ttl, max_ttl_ns)
    first = from_proto(msg.targets[0], msg.header.stamp_ns, ttl, "targets", approach_axis)
    first.check_fresh(now_ns, future_tolerance_ns)
    for t in msg.targets:
        cand = from_proto(t, msg.header.stamp_ns, ttl, "targets", approach_axis)
        if not (np.all(np.isfinite(cand.position_m)) and workspace.contains(cand.position_m)):
            continue
        if reachable is None or reachable(cand.position_m):
            return cand
    raise NoTarget(f"none of {len(msg.targets)} targets lies inside the workspace box and within reach")
