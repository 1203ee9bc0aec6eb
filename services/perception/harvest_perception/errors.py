"""The perception service's exceptions, rooted in :class:`harvest_core.errors.HarvestError`."""

from __future__ import annotations

from harvest_core.errors import HarvestError

__all__ = ["FrameError", "ModelLayoutError", "ModelLoadError", "PerceptionError", "ProviderError"]


class PerceptionError(HarvestError):
    """Root of every error raised on purpose by harvest_perception."""


class ModelLoadError(PerceptionError):
    """The model file is missing or onnxruntime cannot load it."""


class ModelLayoutError(PerceptionError):
    """The ONNX model's inputs, outputs or metadata do not fit the Ultralytics YOLO-seg layout.

    The message says what was expected and what was found.
    """


class ProviderError(PerceptionError):
    """A requested onnxruntime execution provider is unknown or not installed."""


class FrameError(PerceptionError):
    """A frame cannot be segmented (wrong size or shape); the service counts and drops it."""
