"""Typed configuration of the camera service (``[camera]`` table, ``HARVEST_CAMERA__*`` env, ``--set``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from harvest_core.config import KEY_CHUNK, NON_NEGATIVE, Check, Checked, OneOf, Range, ServiceConfig
from harvest_core.errors import ConfigError

BACKENDS = ("realsense", "folder")
RGB_CODECS = ("rgb8", "jpeg", "png")
# librealsense's rs400_visual_preset names (D415/D435 "Visual Presets"); see docs/camera.md.
PRESETS = ("custom", "default", "hand", "high_accuracy", "high_density", "medium_density", "remove_ir_pattern")
RESOLUTION = Range(ge=8, le=4096)  # pixels, either side


def _preset(name: str) -> bool:
    return name in PRESETS or name.endswith(".json")


@dataclass
class RealSenseConfig(Checked):
    """The RealSense backend (pyrealsense2). Colour and depth run at the same size and rate."""

    serial: str = ""  # device serial number (rs-enumerate-devices); empty: the first RealSense found
    # a PRESETS name, or a path to an advanced-mode JSON exported from realsense-viewer
    preset: Annotated[str, Check(_preset, f"one of {', '.join(PRESETS)} or a .json file")] = "default"
    # set on the depth sensor when it allows it; frames are converted to mm anyway
    depth_units_m: Annotated[float, Range(ge=0.00001, le=0.01)] = 0.001
    emitter: bool = True  # the IR projector (texture for stereo on uniform fruit skin)
    auto_exposure: bool = True  # colour auto exposure
    # frames librealsense buffers per stream before dropping the oldest
    queue_size: Annotated[int, Range(ge=1, le=16)] = 2

    def __post_init__(self) -> None:
        self.serial = str(self.serial).strip()
        super().__post_init__()


@dataclass
class FolderConfig:
    """The folder backend: ``rgb/*.png`` and ``depth/*.png`` (16-bit mm) of the same names + intrinsics.json."""

    path: str = ""
    loop: bool = True  # start again after the last pair; False: the service stops after it

    def __post_init__(self) -> None:
        self.path = str(self.path)


@dataclass
class CameraConfig(ServiceConfig):
    backend: Annotated[str, OneOf(BACKENDS)] = "realsense"
    camera_id: Annotated[str, KEY_CHUNK] = "wrist"
    width: Annotated[int, RESOLUTION] = 640  # realsense mode (the folder backend takes its size from intrinsics.json)
    height: Annotated[int, RESOLUTION] = 480
    fps: Annotated[int, Range(ge=1, le=300)] = 30  # device rate (realsense) or replay rate (folder)
    # 0: publish every frame; else at most this many per second (newest wins)
    publish_rate_hz: Annotated[float, NON_NEGATIVE] = 0.0
    rgb_codec: Annotated[str, OneOf(RGB_CODECS)] = "rgb8"
    jpeg_quality: Annotated[int, Range(ge=1, le=100)] = 90
    # no frame for this long: DEGRADED, close and reconnect
    frame_timeout_s: Annotated[float, Range(ge=0.05, le=60)] = 1.0
    reconnect_period_s: Annotated[float, Range(ge=0.01, le=60)] = 1.0  # between attempts to reopen a lost device
    realsense: RealSenseConfig = field(default_factory=RealSenseConfig)
    folder: FolderConfig = field(default_factory=FolderConfig)

    def __post_init__(self) -> None:
        super().__post_init__()  # every field's declared range or choices
        if self.backend == "folder" and not self.folder.path:
            raise ConfigError("folder.path", "the folder backend needs a folder (--folder DIR)")
