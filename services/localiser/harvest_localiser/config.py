"""Typed configuration of the localiser (``[localiser]`` table, ``HARVEST_LOCALISER__*`` env, ``--set``)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from harvest_core.config import ServiceConfig
from harvest_core.errors import ConfigError
from harvest_core.robot import HAND_EYE_QUATERNION_XYZW, HAND_EYE_TRANSLATION_M, HAND_FRAME
from harvest_core.transforms import transform_from

STRATEGIES = ("paper", "robust")


def _finite(name: str, values: tuple[float, ...], n: int) -> None:
    if len(values) != n or not all(math.isfinite(float(v)) for v in values):
        raise ConfigError(name, f"needs {n} finite numbers, got {values!r}")


def _xyz(values: tuple[float, ...]) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in values)
    return x, y, z


@dataclass
class HandEyeConfig:
    """``t_hand_camera``: the camera optical frame in ``panda_hand`` (docs/conventions.md defaults)."""

    translation_m: tuple[float, float, float] = HAND_EYE_TRANSLATION_M
    quaternion_xyzw: tuple[float, float, float, float] = HAND_EYE_QUATERNION_XYZW  # Rz(+90 deg)

    def __post_init__(self) -> None:
        _finite("translation_m", self.translation_m, 3)
        _finite("quaternion_xyzw", self.quaternion_xyzw, 4)
        tx, ty, tz = (float(v) for v in self.translation_m)
        qx, qy, qz, qw = (float(v) for v in self.quaternion_xyzw)
        self.translation_m, self.quaternion_xyzw = (tx, ty, tz), (qx, qy, qz, qw)
        norm = math.sqrt(sum(v * v for v in self.quaternion_xyzw))
        if abs(norm - 1.0) > 1e-3:
            raise ConfigError("quaternion_xyzw", f"must be a unit quaternion (x, y, z, w), norm is {norm:.6f}")
        if max(abs(v) for v in self.translation_m) > 0.5:
            raise ConfigError("translation_m", "a wrist camera further than 0.5 m from the hand is a unit error")

    @property
    def t_hand_camera(self) -> np.ndarray:
        return transform_from(self.translation_m, self.quaternion_xyzw)


@dataclass
class WorkspaceConfig:
    """Axis-aligned box in the base frame (``panda_link0``) outside which no target is published."""

    min_m: tuple[float, float, float] = (0.15, -0.8, -0.05)
    max_m: tuple[float, float, float] = (1.05, 0.8, 1.4)

    def __post_init__(self) -> None:
        _finite("min_m", self.min_m, 3)
        _finite("max_m", self.max_m, 3)
        self.min_m = _xyz(self.min_m)
        self.max_m = _xyz(self.max_m)
        for axis, lo, hi in zip("xyz", self.min_m, self.max_m, strict=True):
            if not lo < hi:
                raise ConfigError("max_m", f"{axis}: max {hi} must exceed min {lo}")

    def contains(self, p_base: np.ndarray) -> bool:
        p = np.asarray(p_base, dtype=float)[:3]
        return bool(np.all(p >= self.min_m) and np.all(p <= self.max_m))


@dataclass
class PaperDepthConfig:
    """The paper's strategy: the depth at the picking pixel."""

    # A hole (0 = no data) at the pixel is filled with the median of the valid depths in the smallest
    # square window around it, growing up to this half-size; beyond it the instance has no depth.
    hole_search_px: int = 5

    def __post_init__(self) -> None:
        if not 0 <= self.hole_search_px <= 50:
            raise ConfigError("hole_search_px", f"must be in [0, 50], got {self.hole_search_px}")


@dataclass
class RobustDepthConfig:
    """Our strategy: a sphere model fitted to the fruit's own visible surface inside the amodal mask."""

    fruit_radius_min_m: float = 0.025  # citrus 50-110 mm across; a prior that rejects leaves and background
    fruit_radius_max_m: float = 0.055
    band_m: float = 0.010  # half-width of the centre-depth cluster (model misfit: fruit are not spheres)
    noise_per_m: float = 0.0029  # depth sigma = noise_per_m * z^2 (D415: subpixel / (f * baseline))
    core_fraction: float = 0.92  # use samples within this fraction of the angular radius (rim is ill-posed)
    min_inliers: int = 12  # fewer visible-surface samples than this: no depth
    full_support_inliers: int = 150  # inliers at which the depth support counts as complete in the quality
    max_samples: int = 4000  # mask pixels used at most (a regular subsample beyond)

    def __post_init__(self) -> None:
        if not 0.0 < self.fruit_radius_min_m < self.fruit_radius_max_m <= 0.5:
            raise ConfigError("fruit_radius_min_m", "need 0 < fruit_radius_min_m < fruit_radius_max_m <= 0.5")
        if not 0.0 < self.band_m <= 0.2:
            raise ConfigError("band_m", f"must be in (0, 0.2], got {self.band_m}")
        if not 0.0 <= self.noise_per_m <= 0.1:
            raise ConfigError("noise_per_m", f"must be in [0, 0.1], got {self.noise_per_m}")
        if not 0.2 <= self.core_fraction <= 1.0:
            raise ConfigError("core_fraction", f"must be in [0.2, 1], got {self.core_fraction}")
        if self.min_inliers < 3:
            raise ConfigError("min_inliers", f"must be >= 3, got {self.min_inliers}")
        if self.max_samples < 100:
            raise ConfigError("max_samples", f"must be >= 100, got {self.max_samples}")
        if self.full_support_inliers < self.min_inliers:
            raise ConfigError("full_support_inliers", "must be >= min_inliers")


@dataclass
class LocalisationConfig:
    """Everything the pure per-instance pipeline needs (no transport settings)."""

    depth_strategy: str = "robust"
    min_score: float = 0.25
    min_mask_px: int = 30
    min_depth_m: float = 0.10
    max_depth_m: float = 3.0
    paper: PaperDepthConfig = field(default_factory=PaperDepthConfig)
    robust: RobustDepthConfig = field(default_factory=RobustDepthConfig)
    hand_eye: HandEyeConfig = field(default_factory=HandEyeConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)

    def __post_init__(self) -> None:
        if self.depth_strategy not in STRATEGIES:
            raise ConfigError("depth_strategy", f"'{self.depth_strategy}' is not one of {', '.join(STRATEGIES)}")
        if not 0.0 <= self.min_score <= 1.0:
            raise ConfigError("min_score", f"must be in [0, 1], got {self.min_score}")
        if self.min_mask_px < 1:
            raise ConfigError("min_mask_px", f"must be >= 1, got {self.min_mask_px}")
        if not 0.0 < self.min_depth_m < self.max_depth_m <= 65.0:
            raise ConfigError("max_depth_m", "need 0 < min_depth_m < max_depth_m <= 65 (uint16 millimetres)")


@dataclass
class LocaliserConfig(ServiceConfig):
    """The service: localisation settings plus streams, caches and the targets' time to live."""

    localisation: LocalisationConfig = field(default_factory=LocalisationConfig)
    # The rgbd stream whose frames are cached: the configured camera (not every camera: another camera's flood
    # would compete for the cache); "*" caches every camera, each in its own cache.
    camera_id: str = "wrist"
    ttl_s: float = 2.0  # targets are stale after stamp + ttl (robot clock)
    max_targets: int = 16
    frame_cache_size: int = 16  # recent frames kept by (camera, seq, stamp) for their depth
    # Frames of another size than the one the camera's masks refer to are kept apart, in this many slots: a flood
    # of them (2 x 2 frames on the camera's own key) evicts only its own kind, never the frames masks come for.
    other_size_cache_size: int = 4
    # Frames admitted per camera and second (per pool), checked before a frame is copied; beyond it rate_limited.
    max_frame_rate_hz: float = 120.0
    # The camera's frame size; frames of another size are dropped (wrong_size) before the cache. 0: any size,
    # the size the masks refer to is learned from their image size (and other sizes kept apart, as above).
    expected_width: int = 0
    expected_height: int = 0
    # Bounded work per mask message: more instances than this is refused whole (too_many_instances) before any
    # mask is decoded; the default is what the perception outputs at most (its max_det, 300).
    max_instances: int = 300
    # A message whose localisation takes longer than this (wall clock) is abandoned (over_budget); the loop goes on.
    message_budget_s: float = 1.0
    max_pending: int = 32  # mask messages waiting for their frame; beyond it the oldest is dropped (pending_full)
    masks_queue_size: int = 64  # mask messages received and not yet taken by the loop; beyond it queue_full
    joint_history_size: int = 2000  # joint states kept (2 s at 1 kHz)
    joint_window_s: float = 0.05  # the joint state used must lie within this of the capture stamp
    pending_timeout_s: float = 0.5  # how long a mask may wait (wall clock) for its frame / a later joint state
    urdf_path: str = ""  # empty: example-robot-data's panda_description/urdf/panda.urdf
    hand_frame: str = HAND_FRAME

    def __post_init__(self) -> None:
        super().__post_init__()
        if not self.camera_id or "/" in self.camera_id:
            raise ConfigError("camera_id", f"'{self.camera_id}' must be a camera id or *")
        if not self.ttl_s > 0:
            raise ConfigError("ttl_s", "must be > 0")
        if self.max_targets < 1:
            raise ConfigError("max_targets", "must be >= 1")
        if self.frame_cache_size < 1:
            raise ConfigError("frame_cache_size", "must be >= 1")
        if not 1 <= self.other_size_cache_size <= 64:
            raise ConfigError("other_size_cache_size", f"must be in [1, 64], got {self.other_size_cache_size}")
        if not 1.0 <= self.max_frame_rate_hz <= 10_000.0:
            raise ConfigError("max_frame_rate_hz", f"must be in [1, 10000], got {self.max_frame_rate_hz}")
        for name in ("expected_width", "expected_height"):
            if not 0 <= getattr(self, name) <= 16384:
                raise ConfigError(name, f"must be in [0, 16384] (0 = any), got {getattr(self, name)}")
        if (self.expected_width == 0) != (self.expected_height == 0):
            raise ConfigError("expected_width", "set both expected_width and expected_height, or neither")
        if not 1 <= self.max_instances <= 100_000:
            raise ConfigError("max_instances", f"must be in [1, 100000], got {self.max_instances}")
        if not 0.0 < self.message_budget_s <= 60.0:
            raise ConfigError("message_budget_s", f"must be in (0, 60], got {self.message_budget_s}")
        if not 1 <= self.max_pending <= 4096:
            raise ConfigError("max_pending", f"must be in [1, 4096], got {self.max_pending}")
        if not 1 <= self.masks_queue_size <= 4096:
            raise ConfigError("masks_queue_size", f"must be in [1, 4096], got {self.masks_queue_size}")
        if self.joint_history_size < 2:
            raise ConfigError("joint_history_size", "must be >= 2")
        if not 0.0 < self.joint_window_s <= 5.0:
            raise ConfigError("joint_window_s", f"must be in (0, 5], got {self.joint_window_s}")
        if not 0.0 <= self.pending_timeout_s <= 10.0:
            raise ConfigError("pending_timeout_s", f"must be in [0, 10], got {self.pending_timeout_s}")

    @property
    def expected_size(self) -> tuple[int, int] | None:
        """(width, height) of the camera's frames when configured, else None (any size)."""
        return (self.expected_width, self.expected_height) if self.expected_width else None
