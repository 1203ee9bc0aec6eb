"""Turning fruit views into labels: Ultralytics YOLO-seg polygon lines and COCO annotations with amodal and
visible RLE masks and the occlusion ratio of each instance."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np
from pycocotools import mask as mask_utils

from harvest_core.masks import bounding_box
from harvest_core.occlusion import ZERO_TOLERANCE, occlusion_level
from harvest_core.rules import Range, check_fields

COCO_CATEGORY = {"id": 1, "name": "citrus", "supercategory": "fruit"}  # YOLO class 0


@dataclass(frozen=True)
class LabelPolicy:
    """Which fruits get a label. Fruits almost entirely hidden are not annotated: no annotator (and no
    model) can see them, and labelling them would teach the model to hallucinate fruit behind leaves."""

    min_amodal_px: Annotated[int, Range(ge=1)] = 80
    min_visible_px: Annotated[int, Range(ge=0)] = 25
    max_occlusion_ratio: Annotated[float, Range(ge=0.0, le=1.0)] = 0.95
    zero_tolerance: float = ZERO_TOLERANCE

    def __post_init__(self) -> None:
        check_fields(self, "labels.")  # the declared ranges

    def accepts(self, amodal_px: int, visible_px: int) -> bool:
        if amodal_px < self.min_amodal_px or visible_px < self.min_visible_px:
            return False
        return 1.0 - visible_px / amodal_px <= self.max_occlusion_ratio


@dataclass
class Instance:
    """One labelled fruit of one image."""

    fruit_id: int
    polygon_px: np.ndarray  # (N, 2) continuous image coordinates, clipped to the image
    amodal: np.ndarray  # bool HxW
    visible: np.ndarray  # bool HxW
    depth_m: float = float("nan")

    @property
    def amodal_px(self) -> int:
        return int(np.count_nonzero(self.amodal))

    @property
    def visible_px(self) -> int:
        return int(np.count_nonzero(self.visible))

    @property
    def occlusion_ratio(self) -> float:
        return 1.0 - self.visible_px / max(self.amodal_px, 1)


def mask_polygon(mask: np.ndarray) -> np.ndarray:
    """Outer polygon of the largest blob of a mask, in continuous coordinates (for warped masks)."""
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    c = max(contours, key=cv2.contourArea)
    c = cv2.approxPolyDP(c, 0.6, True).reshape(-1, 2).astype(float)
    return c + 0.5  # pixel centres -> continuous coordinates


def yolo_line(polygon_px: np.ndarray, width: int, height: int, class_id: int = 0) -> str:
    xy = np.clip(polygon_px / np.array([width, height], dtype=float), 0.0, 1.0)
    return f"{class_id} " + " ".join(f"{v:.6f}" for v in xy.ravel())


def rle(mask: np.ndarray) -> dict:
    enc = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    enc["counts"] = enc["counts"].decode("ascii")
    return enc


def bbox_xywh(mask: np.ndarray) -> list[float]:
    """COCO ``bbox`` (x, y, w, h) as floats; zeros for an empty mask."""
    return [float(v) for v in bounding_box(mask) or (0, 0, 0, 0)]


def coco_annotation(inst: Instance, zero_tolerance: float = ZERO_TOLERANCE) -> dict:
    """COCO fields (``segmentation`` = the AMODAL mask, the evaluated one) plus visible mask and occlusion."""
    ratio = inst.occlusion_ratio
    return {
        "category_id": COCO_CATEGORY["id"],
        "segmentation": rle(inst.amodal),
        "area": float(inst.amodal_px),
        "bbox": bbox_xywh(inst.amodal),
        "iscrowd": 0,
        "amodal_polygon": [float(v) for v in inst.polygon_px.ravel()],
        "visible_segmentation": rle(inst.visible),
        "visible_area": float(inst.visible_px),
        "visible_bbox": bbox_xywh(inst.visible),
        "occlusion_ratio": float(ratio),
        "occlusion_level": occlusion_level(ratio, zero_tolerance).label,
        "fruit_id": int(inst.fruit_id),
        "depth_m": None if not np.isfinite(inst.depth_m) else float(inst.depth_m),
    }
