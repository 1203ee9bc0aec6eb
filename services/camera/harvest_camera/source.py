"""What every frame source offers: open, read the newest aligned capture, close.

A source knows nothing of Zenoh. :class:`Capture` is one aligned RGB-D pair with the intrinsics of the colour
image (depth is registered to it) and the capture stamp on the robot clock, in nanoseconds.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from harvest_core.camera import DISTORTION_MODELS, PinholeCamera

__all__ = ["DISTORTION_MODELS", "Capture", "FrameSource", "Intrinsics"]

# The colour image's pinhole intrinsics and distortion: the one camera model of the stack (harvest_core.camera),
# with the distortion model the device reports (``distortion_model``, DISTORTION_MODELS).
Intrinsics = PinholeCamera


@dataclass
class Capture:
    """One aligned capture: HxWx3 uint8 RGB, HxW uint16 depth in millimetres (0 = no data)."""

    rgb: np.ndarray
    depth_mm: np.ndarray
    intrinsics: Intrinsics
    stamp_ns: int  # capture time on the robot clock
    device_frame: int = 0  # the device's own frame counter (gaps = frames the device or we dropped)
    info: dict[str, str] = field(default_factory=dict)


class FrameSource(abc.ABC):
    """A camera or a stand-in for one. Not thread-safe: one reader."""

    @abc.abstractmethod
    def open(self) -> None:
        """Find and start the device. Raises :class:`~harvest_camera.errors.DeviceNotFound` or CameraError."""

    @abc.abstractmethod
    def read(self, timeout_s: float) -> Capture:
        """The newest complete capture (older queued ones are discarded: newest wins).

        Raises :class:`~harvest_camera.errors.FrameTimeout` when none arrives within ``timeout_s``.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Stop streaming and release the device; safe to call twice or after a failed open."""

    @property
    def description(self) -> str:
        return type(self).__name__

    def __enter__(self) -> FrameSource:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()
