"""The next-best-view decision on localiser targets, without Zenoh: when to look again, the expected fruit, the
views to take, each view's target of the fruit and the fused target to pick.

Pure (numpy and protobuf): the harvester's looking state (``core.Harvester``) decides with these; the
experiments (bringup) start the harvester and record what it decided.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

import numpy as np

from harvest.v1 import targets_pb2
from harvest_core.robot import T_HAND_CAMERA
from harvest_core.transforms import vec3 as vec

from .exposure import DepthView, predicted_exposure
from .fusion import FusedEstimate, ViewEstimate
from .views import ViewCandidate, candidates_around, choose_views


class LookThresholds(Protocol):
    @property
    def min_score(self) -> float: ...

    @property
    def min_quality(self) -> float: ...

    @property
    def max_occlusion(self) -> float: ...


class PlanSettings(Protocol):
    @property
    def angles_deg(self) -> Sequence[float]: ...

    @property
    def standoff_m(self) -> float: ...

    @property
    def min_standoff_m(self) -> float: ...

    @property
    def max_standoff_m(self) -> float: ...

    @property
    def min_separation_deg(self) -> float: ...


def look_reason(best: targets_pb2.PickingTarget | None, cfg: LookThresholds) -> str | None:
    """Why the first view is not enough (``missing``, ``low_score``, ``low_quality``, ``occluded``), or None."""
    if best is None:
        return "missing"
    if best.score < cfg.min_score:
        return "low_score"
    if best.quality < cfg.min_quality:
        return "low_quality"
    if best.occlusion_estimate > cfg.max_occlusion:
        return "occluded"
    return None


def view_estimate(view: int, t: targets_pb2.PickingTarget) -> ViewEstimate | None:
    """The target's sphere as one view's estimate for :func:`~.fusion.fuse`; None without a fitted sphere."""
    if not (t.fruit_radius_m > 0 and t.HasField("centre_base_m")):
        return None
    occ = float(t.occlusion_estimate) if t.occlusion_estimate >= 0 else None
    return ViewEstimate(view, vec(t.centre_base_m), float(t.fruit_radius_m), occ, float(t.quality), float(t.score))


def prior_centre(dv: DepthView, prior_radius_m: float) -> np.ndarray:
    """No target: the canopy on the optical axis (median depth of the image's middle ninth), one prior radius
    further in. The experiment's scenes keep the fruit in the first view."""
    h, w = dv.depth_m.shape
    mid = dv.depth_m[h // 3 : 2 * h // 3, w // 3 : 2 * w // 3]
    z = float(np.median(mid[mid > 0])) if np.any(mid > 0) else 0.4
    p_cam = dv.camera.back_project(np.array([(w - 1) / 2, (h - 1) / 2]), z + prior_radius_m)
    return dv.t_base_camera[:3, :3] @ p_cam + dv.t_base_camera[:3, 3]


def match_target(
    msg: targets_pb2.PickingTargets | None, centre: np.ndarray, exact: bool, match_radius_m: float
) -> targets_pb2.PickingTarget | None:
    """The view's target of the expected fruit: the nearest centre within ``match_radius_m``; with only a prior
    (``exact`` False) the view's best target."""
    if not msg or not msg.targets:
        return None
    if not exact:
        return msg.targets[0]
    best, best_d = None, match_radius_m
    for t in msg.targets:
        p = vec(t.centre_base_m) if t.HasField("centre_base_m") else vec(t.point_base_m)
        d = float(np.linalg.norm(p - centre))
        if d <= best_d:
            best, best_d = t, d
    return best


def standoff(centre: np.ndarray, camera_m: np.ndarray, cfg: PlanSettings) -> float:
    """The views' camera-to-fruit distance: the configured one, else the first view's, clamped."""
    s = cfg.standoff_m or float(np.linalg.norm(np.asarray(centre) - np.asarray(camera_m)))
    return float(np.clip(s, cfg.min_standoff_m, cfg.max_standoff_m))


def plan_views(
    dv: DepthView,
    centre: np.ndarray,
    radius_m: float,
    n: int,
    cfg: PlanSettings,
    reach: Callable[[ViewCandidate], np.ndarray | str],
    t_hand_camera: np.ndarray = T_HAND_CAMERA,
) -> tuple[list[ViewCandidate], list[ViewCandidate]]:
    """All candidate views around the expected fruit (``centre`` / ``radius_m``) seen in ``dv`` and up to ``n``
    chosen: reachable, most exposing first (predicted from ``dv``'s depth), apart from the first view and each
    other."""
    cam0 = dv.t_base_camera[:3, 3]
    cands = candidates_around(centre, cam0, standoff(centre, cam0, cfg), cfg.angles_deg, t_hand_camera)
    chosen = choose_views(
        cands,
        n,
        lambda c: predicted_exposure(dv, centre, radius_m, c.camera_position_m),
        reach,
        dv.t_base_camera[:3, 2],
        cfg.min_separation_deg,
    )
    return cands, chosen


def fused_pick_target(tg: targets_pb2.PickingTarget, fused: FusedEstimate) -> targets_pb2.PickingTarget:
    """The source view's target ``tg`` with the fused centre and radius: what the arm is sent."""
    target = targets_pb2.PickingTarget()
    target.CopyFrom(tg)
    target.centre_base_m.x, target.centre_base_m.y, target.centre_base_m.z = map(float, fused.centre_m)
    target.fruit_radius_m = float(fused.radius_m)
    return target
