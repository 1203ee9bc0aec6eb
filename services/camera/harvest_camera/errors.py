"""Errors of the camera service, rooted in harvest_core's HarvestError."""

from __future__ import annotations

from harvest_core.errors import HarvestError


class CameraError(HarvestError):
    """Root of the errors the camera service raises on purpose."""


class DeviceNotFound(CameraError):
    """No device with the configured serial (unplugged, or claimed by another process)."""


class FrameTimeout(CameraError):
    """No complete colour + depth pair within the configured timeout (unplugged, USB stall)."""


class SourceExhausted(CameraError):
    """A folder source without ``loop`` has published its last frame."""
