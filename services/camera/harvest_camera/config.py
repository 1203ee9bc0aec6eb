"""Typed configuration of the camera service (``[camera]`` table, ``HARVEST_CAMERA__*`` env, ``--set``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from harvest_core.config import ServiceConfig
from harvest_core.errors import ConfigError

BACKENDS = ("realsense", "folder")
RGB_CODECS = ("rgb8", "jpeg", "png")
# librealsense's rs400_visual_preset names (D415/D435 "Visual Presets"); see docs/camera.md.
PRESETS = ("custom", "default", "hand", "high_accuracy", "high_density", "medium_density", "remove_ir_pattern")


@dataclass
class RealSenseConfig:
    """The RealSense backend (pyrealsense2). Colour and depth run at the same size and rate."""

    serial: str = ""  # device serial number (rs-enumerate-devices); empty: the first RealSense found
    preset: str = "default"  # a PRESETS name, or a path to an advanced-mode JSON exported from realsense-viewer
    depth_units_m: float = 0.001  # set on the depth sensor when it allows it; frames are converted to mm anyway
    emitter: bool = True  # the IR projector (texture for stereo on uniform fruit skin)
    auto_exposure: bool = True  # colour auto exposure
    queue_size: int = 2  # frames librealsense buffers per stream before dropping the oldest

    def __post_init__(self) -> None:
        self.serial = str(self.serial).strip()
        if self.preset not in PRESETS and not self.preset.endswith(".json"):
            raise ConfigError("preset", f"'{self.preset}' is not one of {', '.join(PRESETS)} nor a .json file")
        if not 0.00001 <= self.depth_units_m <= 0.01:
            raise ConfigError("depth_units_m", f"must be in [1e-5, 0.01], got {self.depth_units_m}")
        if not 1 <= self.queue_size <= 16:
            raise ConfigError("queue_size", f"must be in [1, 16], got {self.queue_size}")


@dataclass
class FolderConfig:
    """The folder backend: ``rgb/*.png`` and ``depth/*.png`` (16-bit mm) of the same names + intrinsics.json."""

    path: str = ""
    loop: bool = True  # start again after the last pair; False: the service stops after it

    def __post_init__(self) -> None:
        self.path = str(self.path)


@dataclass
class CameraConfig(ServiceConfig):
    backend: str = "realsense"
    camera_id: str = "wrist"
    width: int = 640  # realsense mode (the folder backend takes its size from intrinsics.json)
    height: int = 480
    fps: int = 30  # device rate (realsense) or replay rate (folder)
    publish_rate_hz: float = 0.0  # 0: publish every frame; else at most this many per second (newest wins)
    rgb_codec: str = "rgb8"
    jpeg_quality: int = 90
    frame_timeout_s: float = 1.0  # no frame for this long: DEGRADED, close and reconnect
    reconnect_period_s: float = 1.0  # between attempts to reopen a lost device
    realsense: RealSenseConfig = field(default_factory=RealSenseConfig)
    folder: FolderConfig = field(default_factory=FolderConfig)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.backend not in BACKENDS:
            raise ConfigError("backend", f"'{self.backend}' is not one of {', '.join(BACKENDS)}")
        if not self.camera_id or "/" in self.camera_id or "*" in self.camera_id:
            raise ConfigError("camera_id", f"'{self.camera_id}' must be a non-empty key chunk")
        if not (8 <= self.width <= 4096 and 8 <= self.height <= 4096):
            raise ConfigError("width", f"{self.width}x{self.height} is not a camera resolution")
        if not 1 <= self.fps <= 300:
            raise ConfigError("fps", f"must be in [1, 300], got {self.fps}")
        if self.publish_rate_hz < 0:
            raise ConfigError("publish_rate_hz", "must be >= 0 (0 = every frame)")
        if self.rgb_codec not in RGB_CODECS:
            raise ConfigError("rgb_codec", f"'{self.rgb_codec}' is not one of {', '.join(RGB_CODECS)}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ConfigError("jpeg_quality", f"must be in [1, 100], got {self.jpeg_quality}")
        if not 0.05 <= self.frame_timeout_s <= 60:
            raise ConfigError("frame_timeout_s", f"must be in [0.05, 60], got {self.frame_timeout_s}")
        if not 0.01 <= self.reconnect_period_s <= 60:
            raise ConfigError("reconnect_period_s", f"must be in [0.01, 60], got {self.reconnect_period_s}")
        if self.backend == "folder" and not self.folder.path:
            raise ConfigError("folder.path", "the folder backend needs a folder (--folder DIR)")
