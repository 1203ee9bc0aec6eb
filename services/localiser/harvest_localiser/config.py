"""Typed configuration of the localiser (``[localiser]`` table, ``HARVEST_LOCALISER__*`` env, ``--set``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np

from harvest_core.config import POSITIVE, UNIT, Check, Checked, OneOf, Range, ServiceConfig, Vec
from harvest_core.errors import ConfigError
from harvest_core.robot import HAND_EYE_QUATERNION_XYZW, HAND_EYE_TRANSLATION_M, HAND_FRAME
from harvest_core.transforms import transform_from

STRATEGIES = ("paper", "robust")


XYZ = Annotated[tuple[float, float, float], Vec(3)]


def _unit_norm(q: tuple[float, ...]) -> bool:
    return abs(math.sqrt(sum(v * v for v in q)) - 1.0) <= 1e-3


def _near_hand(t: tuple[float, ...]) -> bool:
    return max(abs(v) for v in t) <= 0.5


@dataclass
class HandEyeConfig(Checked):
    """``t_hand_camera``: the camera optical frame in ``panda_hand`` (docs/conventions.md defaults)."""

    # a wrist camera further than 0.5 m from the hand is a unit error
    translation_m: Annotated[
        tuple[float, float, float], Vec(3), Check(_near_hand, "within 0.5 m of the hand on every axis")
    ] = HAND_EYE_TRANSLATION_M
    quaternion_xyzw: Annotated[
        tuple[float, float, float, float], Vec(4), Check(_unit_norm, "a unit quaternion (x, y, z, w)")
    ] = HAND_EYE_QUATERNION_XYZW  # Rz(+90 deg)

    @property
    def t_hand_camera(self) -> np.ndarray:
        return transform_from(self.translation_m, self.quaternion_xyzw)


@dataclass
class WorkspaceConfig(Checked):
    """Axis-aligned box in the base frame (``panda_link0``) outside which no target is published."""

    min_m: XYZ = (0.15, -0.8, -0.05)
    max_m: XYZ = (1.05, 0.8, 1.4)

    def __post_init__(self) -> None:
        super().__post_init__()
        for axis, lo, hi in zip("xyz", self.min_m, self.max_m, strict=True):
            if not lo < hi:
                raise ConfigError("max_m", f"{axis}: max {hi} must exceed min {lo}")

    def contains(self, p_base: np.ndarray) -> bool:
        p = np.asarray(p_base, dtype=float)[:3]
        return bool(np.all(p >= self.min_m) and np.all(p <= self.max_m))


@dataclass
class PaperDepthConfig(Checked):
    """The paper's strategy: the depth at the picking pixel."""

    # A hole (0 = no data) at the pixel is filled with the median of the valid depths in the smallest
    # square window around it, growing up to this half-size; beyond it the instance has no depth.
    hole_search_px: Annotated[int, Range(ge=0, le=50)] = 5


@dataclass
class RobustDepthConfig(Checked):
    """Our strategy: a sphere model fitted to the fruit's own visible surface inside the amodal mask."""

    fruit_radius_min_m: float = 0.025  # citrus 50-110 mm across; a prior that rejects leaves and background
    fruit_radius_max_m: float = 0.055
    # half-width of the centre-depth cluster (model misfit: fruit are not spheres)
    band_m: Annotated[float, Range(gt=0, le=0.2)] = 0.010
    # depth sigma = noise_per_m * z^2 (D415: subpixel / (f * baseline))
    noise_per_m: Annotated[float, Range(ge=0, le=0.1)] = 0.0029
    # use samples within this fraction of the angular radius (rim is ill-posed)
    core_fraction: Annotated[float, Range(ge=0.2, le=1)] = 0.92
    min_inliers: Annotated[int, Range(ge=3)] = 12  # fewer visible-surface samples than this: no depth
    full_support_inliers: int = 150  # inliers at which the depth support counts as complete in the quality
    max_samples: Annotated[int, Range(ge=100)] = 4000  # mask pixels used at most (a regular subsample beyond)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.fruit_radius_min_m < self.fruit_radius_max_m <= 0.5:
            raise ConfigError("fruit_radius_min_m", "need 0 < fruit_radius_min_m < fruit_radius_max_m <= 0.5")
        if self.full_support_inliers < self.min_inliers:
            raise ConfigError("full_support_inliers", "must be >= min_inliers")


@dataclass
class LocalisationConfig(Checked):
    """Everything the pure per-instance pipeline needs (no transport settings)."""

    depth_strategy: Annotated[str, OneOf(STRATEGIES)] = "robust"
    min_score: Annotated[float, UNIT] = 0.25
    min_mask_px: Annotated[int, Range(ge=1)] = 30
    min_depth_m: float = 0.10
    max_depth_m: float = 3.0
    paper: PaperDepthConfig = field(default_factory=PaperDepthConfig)
    robust: RobustDepthConfig = field(default_factory=RobustDepthConfig)
    hand_eye: HandEyeConfig = field(default_factory=HandEyeConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 < self.min_depth_m < self.max_depth_m <= 65.0:
            raise ConfigError("max_depth_m", "need 0 < min_depth_m < max_depth_m <= 65 (uint16 millimetres)")


@dataclass
class LocaliserConfig(ServiceConfig):
    """The service: localisation settings plus streams, caches and the targets' time to live."""

    localisation: LocalisationConfig = field(default_factory=LocalisationConfig)
    # The rgbd stream whose frames are cached: the configured camera (not every camera: another camera's flood
    # would compete for the cache); "*" caches every camera, each in its own cache.
    camera_id: Annotated[str, Check(lambda c: bool(c) and "/" not in c, "a camera id or *")] = "wrist"
    ttl_s: Annotated[float, POSITIVE] = 2.0  # targets are stale after stamp + ttl (robot clock)
    max_targets: Annotated[int, Range(ge=1)] = 16
    frame_cache_size: Annotated[int, Range(ge=1)] = 16  # recent frames kept by (camera, seq, stamp) for their depth
    # Frames of another size than the one the camera's masks refer to are kept apart, in this many slots: a flood
    # of them (2 x 2 frames on the camera's own key) evicts only its own kind, never the frames masks come for.
    other_size_cache_size: Annotated[int, Range(ge=1, le=64)] = 4
    # Frames admitted per camera and second (per pool), checked before a frame is copied; beyond it rate_limited.
    max_frame_rate_hz: Annotated[float, Range(ge=1, le=10_000)] = 120.0
    # The camera's frame size; frames of another size are dropped (wrong_size) before the cache. 0: any size,
    # the size the masks refer to is learned from their image size (and other sizes kept apart, as above).
    expected_width: Annotated[int, Range(ge=0, le=16384)] = 0
    expected_height: Annotated[int, Range(ge=0, le=16384)] = 0
    # Bounded work per mask message: more instances than this is refused whole (too_many_instances) before any
    # mask is decoded; the default is what the perception outputs at most (its max_det, 300).
    max_instances: Annotated[int, Range(ge=1, le=100_000)] = 300
    # A message whose localisation takes longer than this (wall clock) is abandoned (over_budget); the loop goes on.
    message_budget_s: Annotated[float, Range(gt=0, le=60)] = 1.0
    # mask messages waiting for their frame; beyond it the oldest is dropped (pending_full)
    max_pending: Annotated[int, Range(ge=1, le=4096)] = 32
    # mask messages received and not yet taken by the loop; beyond it queue_full
    masks_queue_size: Annotated[int, Range(ge=1, le=4096)] = 64
    joint_history_size: Annotated[int, Range(ge=2)] = 2000  # joint states kept (2 s at 1 kHz)
    # the joint state used must lie within this of the capture stamp
    joint_window_s: Annotated[float, Range(gt=0, le=5)] = 0.05
    # how long a mask may wait (wall clock) for its frame / a later joint state
    pending_timeout_s: Annotated[float, Range(ge=0, le=10)] = 0.5
    urdf_path: str = ""  # empty: example-robot-data's panda_description/urdf/panda.urdf
    hand_frame: str = HAND_FRAME

    def __post_init__(self) -> None:
        super().__post_init__()  # every field's declared range or choices
        if (self.expected_width == 0) != (self.expected_height == 0):
            raise ConfigError("expected_width", "set both expected_width and expected_height, or neither")

    @property
    def expected_size(self) -> tuple[int, int] | None:
        """(width, height) of the camera's frames when configured, else None (any size)."""
        return (self.expected_width, self.expected_height) if self.expected_width else None
