"""Picking pixel of an amodal mask: the argmax of the Euclidean distance transform (paper eq. 12).

P* = argmax_{p in M} min_{b in B} ||p - b||_2 with M the mask pixels and B the background pixels *of the
image*: pixels beyond the image border are neither, so a fruit clipped by the border keeps its clearance
there (OpenCV treats the outside of the array the same way). Masks travel as crops of their box; the crop is
padded with background on every side that lies inside the image, which keeps the result exact (the nearest
background pixel of a crop pixel is inside the crop or on the ring just outside it).

Ties (plateaus of the EDT: discs of even diameter, stadiums, rings) are broken deterministically: the tied
pixels' centroid when it lies on the plateau, else the tied pixel nearest that centroid, then the smallest
(v, u). A disc therefore gives its centre, sub-pixel when its centre is between pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .errors import EMPTY_MASK, Rejected

# DIST_MASK_PRECISE returns exact distances (square roots of integers); ties are closer than this.
_TIE_PX = 1e-4


@dataclass(frozen=True)
class PickingPixel:
    u: float  # column, pixel-centre coordinates of the full frame
    v: float  # row
    clearance_px: float  # distance to the nearest background pixel (the EDT maximum)


def distance_transform(crop: np.ndarray, pad: tuple[bool, bool, bool, bool] = (True, True, True, True)) -> np.ndarray:
    """EDT of a boolean crop; ``pad`` (left, top, right, bottom) adds a background ring on those sides."""
    left, top, right, bottom = (int(p) for p in pad)
    m = np.zeros((crop.shape[0] + top + bottom, crop.shape[1] + left + right), np.uint8)
    m[top : top + crop.shape[0], left : left + crop.shape[1]] = crop
    d = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return d[top : top + crop.shape[0], left : left + crop.shape[1]]


def _tie_break(rows: np.ndarray, cols: np.ndarray) -> tuple[float, float]:
    cv_, cu = float(rows.mean()), float(cols.mean())
    ri, ci = int(round(cv_)), int(round(cu))
    if np.any((rows == ri) & (cols == ci)):
        return cu, cv_
    d2 = (rows - cv_) ** 2 + (cols - cu) ** 2
    order = np.lexsort((cols, rows, d2))  # nearest the centroid, then smallest row, then smallest column
    return float(cols[order[0]]), float(rows[order[0]])


def picking_pixel_crop(
    crop: np.ndarray, x0: int = 0, y0: int = 0, image_size: tuple[int, int] | None = None
) -> PickingPixel:
    """Picking pixel of a mask given as a crop at (x0, y0) of an image of ``image_size`` = (width, height).

    Without ``image_size`` the crop is the whole image (its edges are the image border).
    """
    crop = np.asarray(crop, dtype=bool)
    if crop.ndim != 2 or not crop.any():
        raise Rejected(EMPTY_MASK, "mask has no pixels")
    h, w = crop.shape
    if image_size is None:
        pad = (False, False, False, False)
    else:
        width, height = image_size
        pad = (x0 > 0, y0 > 0, x0 + w < width, y0 + h < height)
    dist = distance_transform(crop.view(np.uint8), pad)
    dmax = float(dist.max())
    if not np.isfinite(dmax) or dmax > 1e9:
        # Every pixel of the image is fruit: eq. 12 has no background to measure from.
        raise Rejected(EMPTY_MASK, "mask covers the whole image; eq. 12 needs background pixels")
    rows, cols = np.nonzero(dist >= dmax - _TIE_PX)
    u, v = _tie_break(rows, cols)
    return PickingPixel(u=u + x0, v=v + y0, clearance_px=dmax)


def picking_pixel(mask: np.ndarray) -> tuple[float, float, float]:
    """(u, v, clearance_px) of a full-frame boolean mask (paper eq. 12)."""
    mask = np.asarray(mask, dtype=bool)
    rows = np.flatnonzero(mask.any(axis=1))
    if rows.size == 0:
        raise Rejected(EMPTY_MASK, "mask has no pixels")
    cols = np.flatnonzero(mask.any(axis=0))
    y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
    p = picking_pixel_crop(mask[y0:y1, x0:x1], int(x0), int(y0), (mask.shape[1], mask.shape[0]))
    return p.u, p.v, p.clearance_px
