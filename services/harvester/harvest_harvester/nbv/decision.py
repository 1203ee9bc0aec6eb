"""The next-best-view decision as a message (``harvest.v1.ViewDecision`` on ``experiment/views``).

Pure (numpy and protobuf): the harvester's looking state builds one when the views are chosen
(``VIEW_PHASE_PLANNED``) and one when they are taken and fused (``VIEW_PHASE_DONE``), from the candidates and its
per-view records; bringup's experiment writes a trial's views to ``trials.jsonl`` from them, recordings and
``harvest foxglove`` draw them (harvest_record.foxglove_scene).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from harvest.v1 import header_pb2, views_pb2
from harvest_core.robot import BASE_FRAME
from harvest_core.transforms import set_pose

from .views import ViewCandidate

__all__ = ["decision_message"]


def _set_vec(v: header_pb2.Vector3, p) -> None:
    v.x, v.y, v.z = (float(x) for x in p)


def _f(x, unknown: float = -1.0) -> float:
    return unknown if x is None else float(x)


def decision_message(
    *,
    robot: str,
    trial: int,
    stamp_ns: int,
    reason: str,
    expected_centre_m: np.ndarray,
    expected_radius_m: float,
    prior: bool,
    candidates: Sequence[ViewCandidate],
    chosen: Sequence[ViewCandidate],
    views: Sequence[tuple[dict, np.ndarray | None]],
    done: bool = False,
    fused_centre_m: np.ndarray | None = None,
    fused_radius_m: float = 0.0,
    source_view: int | None = None,
    fused_views: Sequence[int] = (),
    spread_mm: float | None = None,
    refreshed: bool = False,
    look_s: float = 0.0,
) -> views_pb2.ViewDecision:
    """One ``ViewDecision``. ``views``: the per-view records (the ``views`` of a trial record) with each view's
    ``t_base_camera`` (None: unknown)."""
    msg = views_pb2.ViewDecision(
        trial=trial,
        reason=reason,
        phase=views_pb2.VIEW_PHASE_DONE if done else views_pb2.VIEW_PHASE_PLANNED,
        expected_radius_m=float(expected_radius_m),
        expectation_is_prior=prior,
        look_s=float(look_s),
        target_refreshed=refreshed,
        source_view=-1 if source_view is None else int(source_view),
    )
    msg.header.stamp_ns, msg.header.seq = int(stamp_ns), int(trial)
    msg.header.frame_id, msg.header.robot_id = BASE_FRAME, robot
    _set_vec(msg.expected_centre_base_m, expected_centre_m)
    chosen_ids = {id(c) for c in chosen}
    for c in candidates:
        m = msg.candidates.add(
            yaw_deg=float(c.yaw_deg),
            pitch_deg=float(c.pitch_deg),
            predicted_exposure=_f(c.exposure),
            refused=c.refused,
            chosen=id(c) in chosen_ids,
        )
        set_pose(m.camera_pose_base, c.t_base_camera)
    for rec, t_cam in views:
        v = msg.views.add(
            view=int(rec["view"]),
            outcome=str(rec.get("outcome", "")),
            detail=str(rec.get("detail", "")),
            predicted_exposure=_f(rec.get("predicted_exposure")),
            occlusion_estimate=_f(rec.get("occlusion_estimate")),
            score=_f(rec.get("score"), 0.0),
            radius_m=_f(rec.get("radius_m"), 0.0),
            true_occlusion=_f(rec.get("true_occlusion")),
            move_s=_f(rec.get("move_s"), 0.0),
        )
        if t_cam is not None:
            set_pose(v.camera_pose_base, t_cam)
        if rec.get("centre_base_m") is not None:
            _set_vec(v.centre_base_m, rec["centre_base_m"])
    if fused_centre_m is not None:
        msg.fused = True
        _set_vec(msg.fused_centre_base_m, fused_centre_m)
        msg.fused_radius_m = float(fused_radius_m)
        msg.fused_views.extend(int(v) for v in fused_views)
        msg.fusion_spread_mm = _f(spread_mm, 0.0)
    return msg
