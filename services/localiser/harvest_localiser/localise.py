"""The per-instance pipeline: amodal mask -> picking pixel -> depth -> camera point -> base point.

``p_base = t_base_hand(q) @ t_hand_camera @ p_camera`` (paper Fig. 6a): back-projection with the frame's
intrinsics (eq. 13), the hand-eye transform from config, then the Panda's forward kinematics at the joint
state nearest the capture stamp. Pure: arrays and protobuf messages in, dataclasses out, no Zenoh.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harvest.v1 import perception_pb2, targets_pb2
from harvest_core.camera import PinholeCamera
from harvest_core.errors import DecodeError
from harvest_core.masks import decode_crop
from harvest_core.robot import BASE_FRAME
from harvest_core.transforms import set_pose, transform_points

from .config import LocalisationConfig
from .depth import DepthEstimate, MaskCrop, estimate_depth
from .errors import (
    BAD_BOX,
    BAD_MASK,
    BAD_OCCLUSION,
    BAD_SCORE,
    EMPTY_MASK,
    LOW_SCORE,
    NO_DEPTH,
    OUT_OF_WORKSPACE,
    LocaliserError,
    Rejected,
)
from .picking import PickingPixel, picking_pixel_crop

BOX_SLACK_PX = 1.0  # perception clips its boxes to the frame; this much float rounding is tolerated


class OverBudget(LocaliserError):
    """A mask message's localisation ran past its time budget: abandoned whole."""


@dataclass(frozen=True)
class Target:
    """One localised fruit. ``front_*``: the front-surface picking point (what ``PickingTarget.point_*_m``
    carries for every strategy, where the arm aims); ``centre_*``: the fruit's centre estimate."""

    instance_id: int
    pick: PickingPixel
    depth: DepthEstimate
    front_camera: np.ndarray
    front_base: np.ndarray
    centre_camera: np.ndarray
    centre_base: np.ndarray
    quality: float
    occlusion_estimate: float
    score: float

    def to_proto(self) -> targets_pb2.PickingTarget:
        t = targets_pb2.PickingTarget(
            instance_id=self.instance_id,
            depth_m=self.depth.depth_m,
            quality=self.quality,
            occlusion_estimate=self.occlusion_estimate,
            score=self.score,
            depth_strategy=self.depth.strategy,
            fruit_radius_m=self.depth.radius_m,
        )
        t.picking_pixel.u, t.picking_pixel.v = self.pick.u, self.pick.v
        # The contract (targets.proto, docs/conventions.md): point_* is the front-surface picking point for
        # every strategy, the arm's approach aims at it; the centre estimate travels beside it.
        vectors = [(t.point_camera_m, self.front_camera), (t.point_base_m, self.front_base)]
        if self.depth.radius_m > 0:
            vectors.append((t.centre_base_m, self.centre_base))
        for vec, p in vectors:
            vec.x, vec.y, vec.z = (float(c) for c in p)
        return t


def quality(score: float, est: DepthEstimate, occlusion: float) -> float:
    """Detection score x depth support x visibility (sqrt: half-hidden fruit are still worth trying)."""
    visibility = 1.0 if occlusion < 0 else math.sqrt(max(0.0, 1.0 - occlusion))
    return float(np.clip(score * est.support * visibility, 0.0, 1.0))


def priority_key(t: Target) -> tuple[float, float]:
    """Harvest priority, best first: quality, then the nearer fruit (less to disturb on the way)."""
    return (-round(t.quality, 3), float(np.linalg.norm(t.front_camera)))


def localise_instance(
    mask: MaskCrop,
    depth_mm: np.ndarray,
    cam: PinholeCamera,
    t_base_camera: np.ndarray,
    cfg: LocalisationConfig,
    score: float = 1.0,
    instance_id: int = 0,
    occlusion_ratio: float = -1.0,
    strategy: str | None = None,
) -> Target:
    """One target from one amodal mask, or :class:`Rejected` with the reason."""
    if score < cfg.min_score:
        raise Rejected(LOW_SCORE, f"score {score:.2f} < min_score {cfg.min_score}")
    if mask.area_px < cfg.min_mask_px:
        raise Rejected(EMPTY_MASK, f"{mask.area_px} px < min_mask_px {cfg.min_mask_px}")
    pick = picking_pixel_crop(mask.crop, mask.x0, mask.y0, (mask.width, mask.height))
    est = estimate_depth(depth_mm, mask, pick, cam, cfg, strategy)
    front, centre = np.asarray(est.front_camera, dtype=float), np.asarray(est.centre_camera, dtype=float)
    if not (np.all(np.isfinite(front)) and np.all(np.isfinite(centre))) or front[2] <= 0:
        raise Rejected(NO_DEPTH, "depth estimate is not in front of the camera")
    front_base = transform_points(t_base_camera, front)
    if not cfg.workspace.contains(front_base):
        raise Rejected(OUT_OF_WORKSPACE, f"point {np.round(front_base, 3).tolist()} m in the base frame")
    occlusion = occlusion_ratio if occlusion_ratio >= 0 else est.occlusion_estimate
    return Target(
        instance_id=instance_id,
        pick=pick,
        depth=est,
        front_camera=front,
        front_base=front_base,
        centre_camera=centre,
        centre_base=transform_points(t_base_camera, centre),
        quality=quality(score, est, occlusion),
        occlusion_estimate=float(occlusion),
        score=float(score),
    )


def check_instance(inst: perception_pb2.InstanceMask, width: int, height: int) -> None:
    """Refuse an instance whose score, box or occlusion ratio is out of range, before its mask is decoded."""
    score = float(inst.score)
    if not 0.0 <= score <= 1.0:  # NaN fails both comparisons
        raise Rejected(BAD_SCORE, f"score {score} is not in [0, 1]")
    occlusion = float(inst.occlusion_ratio)
    if inst.HasField("visible_mask") and not (occlusion == -1.0 or 0.0 <= occlusion <= 1.0):
        raise Rejected(BAD_OCCLUSION, f"occlusion ratio {occlusion} is neither -1 nor in [0, 1]")
    if inst.HasField("box"):
        b = inst.box
        x0, y0, x1, y1 = float(b.x_min), float(b.y_min), float(b.x_max), float(b.y_max)
        s = BOX_SLACK_PX
        if not (-s <= x0 <= x1 <= width + s and -s <= y0 <= y1 <= height + s):  # NaN fails too
            raise Rejected(BAD_BOX, f"box ({x0}, {y0}, {x1}, {y1}) is not inside the {width}x{height} frame")


def mask_crop(msg: perception_pb2.CompactMask, width: int, height: int) -> MaskCrop:
    # Bounds first: a crop that cannot fit the depth frame is refused before anything is allocated for it.
    if msg.x + msg.width > width or msg.y + msg.height > height:
        raise Rejected(BAD_MASK, f"crop {msg.x},{msg.y} {msg.width}x{msg.height} exceeds the {width}x{height} frame")
    try:
        crop = decode_crop(msg)
    except DecodeError as exc:
        raise Rejected(BAD_MASK, str(exc)) from None
    return MaskCrop(crop, int(msg.x), int(msg.y), width, height)


def localise_masks(
    masks: perception_pb2.InstanceMasks,
    depth_mm: np.ndarray,
    cam: PinholeCamera,
    t_base_camera: np.ndarray,
    cfg: LocalisationConfig,
    max_targets: int | None = None,
    deadline: float | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> tuple[list[Target], Counter[str]]:
    """Targets of every instance, ordered by harvest priority, and the count of rejects by reason.

    With ``deadline`` (on ``clock``), :class:`OverBudget` is raised as soon as an instance ends past it: the
    message's work is bounded by the deadline plus one instance's (itself bounded: crops fit the frame, the
    depth fit subsamples)."""
    rejects: Counter[str] = Counter()
    h, w = depth_mm.shape
    if (masks.image_width and masks.image_width != w) or (masks.image_height and masks.image_height != h):
        rejects[BAD_MASK] += len(masks.instances)
        return [], rejects
    targets: list[Target] = []
    for k, inst in enumerate(masks.instances):
        if deadline is not None and k and clock() > deadline:
            raise OverBudget(f"{k} of {len(masks.instances)} instances done when the budget ran out")
        try:
            check_instance(inst, w, h)
            crop = mask_crop(inst.amodal_mask, w, h)
            targets.append(
                localise_instance(
                    crop,
                    depth_mm,
                    cam,
                    t_base_camera,
                    cfg,
                    inst.score,
                    inst.instance_id,
                    inst.occlusion_ratio if inst.HasField("visible_mask") else -1.0,
                )
            )
        except Rejected as exc:
            rejects[exc.reason] += 1
    targets.sort(key=priority_key)
    if max_targets is not None:
        targets = targets[:max_targets]
    return targets, rejects


def targets_msg(
    targets: list[Target],
    stamp_ns: int,
    seq: int,
    robot_id: str,
    ttl_s: float,
    output_seq: int,
    t_base_camera: np.ndarray | None = None,
) -> targets_pb2.PickingTargets:
    msg = targets_pb2.PickingTargets(ttl_ns=int(round(ttl_s * 1e9)), output_seq=output_seq)
    if t_base_camera is not None:
        set_pose(msg.camera_pose_base, t_base_camera)
    msg.header.stamp_ns = stamp_ns
    msg.header.seq = seq
    msg.header.frame_id = BASE_FRAME
    msg.header.robot_id = robot_id
    msg.targets.extend(t.to_proto() for t in targets)
    return msg
