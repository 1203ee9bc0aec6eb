"""Letterbox an RGB frame into the model's input tensor, exactly as Ultralytics' ``LetterBox`` does.

Ultralytics (``ultralytics/data/augment.py`` ``LetterBox(auto=False, scaleup=True, center=True)``, the mode its
predictor uses for a fixed-size ONNX model): scale ``r = min(H/h, W/w)``, resized size ``round(w*r) x round(h*r)``
(Python's round), bilinear ``cv2.resize`` (skipped when the size already matches), padding split as
``round(d/2 - 0.1)`` before and ``round(d/2 + 0.1)`` after, pad value 114, then ``/ 255`` to float. The inverse
mapping (:meth:`LetterboxGeometry.boxes_to_source`) is the one of ``ultralytics.utils.ops.scale_boxes``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import FrameError

__all__ = ["PAD_VALUE", "Letterbox", "LetterboxGeometry", "letterbox_geometry"]

PAD_VALUE = 114


@dataclass(frozen=True)
class LetterboxGeometry:
    """Where a ``src_hw`` frame lands in the ``dst_hw`` model input."""

    src_hw: tuple[int, int]
    dst_hw: tuple[int, int]
    new_hw: tuple[int, int]  # size of the resized frame inside the input
    pad_top: int
    pad_left: int

    @property
    def gain_xy(self) -> tuple[float, float]:
        """Input pixels per source pixel along x and y (they differ slightly because each side is rounded)."""
        return self.new_hw[1] / self.src_hw[1], self.new_hw[0] / self.src_hw[0]

    def boxes_to_source(self, boxes: np.ndarray) -> np.ndarray:
        """Map xyxy boxes from input to source pixels in place and clip them to the frame (``scale_boxes``)."""
        gx, gy = self.gain_xy
        boxes[:, [0, 2]] -= self.pad_left
        boxes[:, [1, 3]] -= self.pad_top
        boxes[:, [0, 2]] /= gx
        boxes[:, [1, 3]] /= gy
        h, w = self.src_hw
        np.clip(boxes[:, 0::2], 0, w, out=boxes[:, 0::2])
        np.clip(boxes[:, 1::2], 0, h, out=boxes[:, 1::2])
        return boxes


def letterbox_geometry(src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> LetterboxGeometry:
    h, w = src_hw
    dh_, dw_ = dst_hw
    r = min(dh_ / h, dw_ / w)
    new_w, new_h = max(round(w * r), 1), max(round(h * r), 1)
    pad_w, pad_h = (dw_ - new_w) / 2, (dh_ - new_h) / 2
    return LetterboxGeometry(
        src_hw=(h, w), dst_hw=(dh_, dw_), new_hw=(new_h, new_w), pad_top=round(pad_h - 0.1), pad_left=round(pad_w - 0.1)
    )


class Letterbox:
    """Fills one reusable ``[1, 3, H, W]`` input tensor per call.

    The padding is written once per frame size; a frame then costs one ``cv2.resize`` into a reused buffer and one
    scaled copy of the content region. The tensor returned is overwritten by the next call.
    """

    def __init__(self, dst_hw: tuple[int, int], dtype: np.dtype | type = np.float32) -> None:
        self.dst_hw = (int(dst_hw[0]), int(dst_hw[1]))
        self.dtype = np.dtype(dtype)
        self.tensor = np.empty((1, 3, *self.dst_hw), self.dtype)
        self._geometry: LetterboxGeometry | None = None
        self._resized: np.ndarray | None = None
        self._scale = self.dtype.type(255)

    def geometry(self, src_hw: tuple[int, int]) -> LetterboxGeometry:
        src = (int(src_hw[0]), int(src_hw[1]))
        if self._geometry is None or self._geometry.src_hw != src:
            g = letterbox_geometry(src, self.dst_hw)
            self.tensor.fill(self.dtype.type(PAD_VALUE) / self._scale)
            nh, nw = g.new_hw
            self._resized = None if (nh, nw) == g.src_hw else np.empty((nh, nw, 3), np.uint8)
            self._geometry = g
        return self._geometry

    def __call__(self, rgb: np.ndarray) -> tuple[np.ndarray, LetterboxGeometry]:
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise FrameError(f"expected an HxWx3 uint8 RGB image, got shape {rgb.shape} {rgb.dtype}")
        g = self.geometry(rgb.shape[:2])
        nh, nw = g.new_hw
        if self._resized is not None:
            img = cv2.resize(rgb, (nw, nh), dst=self._resized, interpolation=cv2.INTER_LINEAR)
        else:
            img = rgb
        top, left = g.pad_top, g.pad_left
        for c in range(3):  # per channel: strided uint8 read, contiguous float write, no temporaries
            np.divide(
                img[:, :, c], self._scale, out=self.tensor[0, c, top : top + nh, left : left + nw], casting="unsafe"
            )
        return self.tensor, g
