"""Offline segmentation of image files: overlay PNGs and a COCO results JSON (used by ``harvest segment``)."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .segment import Instance, Segmenter

__all__ = ["IMAGE_SUFFIXES", "OfflineSummary", "coco_rle", "draw_overlay", "find_images", "segment_images"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp")


def find_images(source: Path, recursive: bool = False) -> list[Path]:
    if source.is_file():
        return [source]
    if not source.is_dir():
        return []
    pattern = "**/*" if recursive else "*"
    return sorted(p for p in source.glob(pattern) if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def coco_rle(mask: np.ndarray) -> dict:
    """COCO's uncompressed RLE of a full-frame bool mask: column-major runs, starting with a run of zeros."""
    flat = np.asarray(mask, bool).ravel(order="F")
    change = np.flatnonzero(flat[1:] != flat[:-1]) + 1
    bounds = np.concatenate(([0], change, [flat.size]))
    counts = np.diff(bounds).tolist()
    if flat.size and flat[0]:
        counts = [0, *counts]
    return {"size": [int(mask.shape[0]), int(mask.shape[1])], "counts": counts}


def _color(k: int) -> tuple[int, int, int]:
    hue = (k * 47) % 180  # spread hues; OpenCV hue is 0..179
    hsv = np.array([[[hue, 220, 255]]], dtype=np.uint8)
    r, g, b = (int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0])
    return r, g, b


LEGEND_FONT = cv2.FONT_HERSHEY_SIMPLEX
LEGEND_SCALE = 0.42


def _legend_corner(h: int, w: int, lw: int, lh: int, avoid) -> tuple[int, int]:
    """The top-left of an ``lw`` x ``lh`` legend in the image corner that covers the least of the ``avoid`` boxes
    (x0, y0, x1, y1; each grown upwards by a label's height)."""
    corners = [(0, 0), (w - lw, 0), (0, h - lh), (w - lw, h - lh)]

    def covered(c: tuple[int, int]) -> float:
        x, y = c
        area = 0.0
        for x0, y0, x1, y1 in avoid:
            y0 -= 20
            area += max(0.0, min(x + lw, x1) - max(x, x0)) * max(0.0, min(y + lh, y1) - max(y, y0))
        return area

    return min(corners, key=covered)  # ties: the first, top left


def draw_legend(img: np.ndarray, entries: list[tuple[tuple[int, int, int] | None, str]], avoid=()) -> np.ndarray:
    """``img`` with a legend in one of its corners, in place: one row per ``(colour, text)`` entry, a swatch of
    ``colour`` (in ``img``'s channel order; None: text only) before its text, on a dark panel; sized to the image
    (a 4000 px photo's legend is a 640 px frame's, scaled) and in the corner that hides the least of the ``avoid``
    boxes (the detections drawn)."""
    k = max(1, round(img.shape[1] / 1000))
    scale, thick = LEGEND_SCALE * k, k
    (_, th), base = cv2.getTextSize("Ag", LEGEND_FONT, scale, thick)
    row = th + base + 6 * k
    sw = 14 * k
    h, w = img.shape[:2]
    lw = min(w, 8 * k + max(cv2.getTextSize(t, LEGEND_FONT, scale, thick)[0][0] for _, t in entries) + sw + 8 * k)
    lh = min(h, 4 * k + row * len(entries))
    x0, y0 = _legend_corner(h, w, lw, lh, avoid)
    panel = img[y0 : y0 + lh, x0 : x0 + lw]
    panel[:] = (panel * 0.35).astype(img.dtype)  # darken, so the text reads on any photo
    for i, (colour, text) in enumerate(entries):
        y = y0 + 4 * k + i * row
        x = x0 + 6 * k
        if colour is not None:
            cv2.rectangle(img, (x, y + 2 * k), (x + sw, y + row - 4 * k), colour, -1)
            x += sw + 6 * k
        cv2.putText(img, text, (x, y + th + 2 * k), LEGEND_FONT, scale, (255, 255, 255), thick, cv2.LINE_AA)
    return img


# What the colours of a `harvest segment` overlay mean (they are one per instance, not per class)
SEGMENT_LEGEND = "colour: one per instance; tint: amodal mask (hidden part too); box + label: class, score"


def draw_overlay(rgb: np.ndarray, instances: list[Instance], alpha: float = 0.45) -> np.ndarray:
    """The image (RGB) with each amodal mask tinted, outlined and boxed, labelled with class and score, and a
    legend saying so (in the corner that hides the fewest instances)."""
    out = rgb.copy()
    for k, inst in enumerate(instances):
        color = _color(k)
        h, w = inst.mask.shape
        x, y = inst.mask_x, inst.mask_y
        roi = out[y : y + h, x : x + w]
        tint = np.empty_like(roi)
        tint[:] = color
        blended = cv2.addWeighted(roi, 1.0 - alpha, tint, alpha, 0.0)
        roi[inst.mask] = blended[inst.mask]
        contours, _ = cv2.findContours(inst.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, color, 2, offset=(x, y))
        x0, y0, x1, y1 = (int(round(v)) for v in inst.box)
        cv2.rectangle(out, (x0, y0), (x1, y1), color, 1)
        label = f"{inst.class_name} {inst.score:.2f}"
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.45, 1)
        ty = max(y0, th + 4)
        cv2.rectangle(out, (x0, ty - th - 4), (x0 + tw + 4, ty), color, -1)
        cv2.putText(out, label, (x0 + 2, ty - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    swatches = [_color(k) for k in range(min(3, len(instances)))] or [_color(0)]
    return draw_legend(
        out,
        [
            (swatches[0], f"{len(instances)} instance(s): {SEGMENT_LEGEND.split('; ')[0]}"),
            (None, SEGMENT_LEGEND.split("; ")[1]),
            (None, SEGMENT_LEGEND.split("; ")[2]),
        ],
        avoid=[tuple(inst.box) for inst in instances],
    )


@dataclass
class OfflineSummary:
    images: int
    instances: int
    failed: int
    mean_ms: float
    coco_path: Path


def _progress(items: list[Path]) -> Iterable[Path]:
    try:
        from tqdm import tqdm  # optional: a progress bar when tqdm is installed
    except ImportError:
        return items
    return tqdm(items, desc="segment", unit="img", disable=len(items) < 2)


def segment_images(segmenter: Segmenter, images: list[Path], out_dir: Path, overlays: bool = True) -> OfflineSummary:
    """Segment ``images``; write ``out_dir/masks.json`` (COCO) and, with ``overlays``, one PNG per image."""
    out_dir.mkdir(parents=True, exist_ok=True)
    info = segmenter.info
    coco: dict = {
        "info": {"description": f"harvest segment with {info.model_id}", "model": info.path},
        "categories": [{"id": cid, "name": name} for cid, name in sorted(info.names.items())],
        "images": [],
        "annotations": [],
    }
    failed = 0
    total_ms = 0.0
    used_names: set[str] = set()
    for image_id, path in enumerate(_progress(images), start=1):
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            log.warning("cannot read %s as an image; skipped", path)
            failed += 1
            continue
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        t0 = time.perf_counter()
        instances = segmenter.segment(rgb)
        total_ms += (time.perf_counter() - t0) * 1e3
        h, w = rgb.shape[:2]
        coco["images"].append({"id": image_id, "file_name": str(path), "width": w, "height": h})
        for inst in instances:
            x0, y0, x1, y1 = inst.box
            coco["annotations"].append(
                {
                    "id": len(coco["annotations"]) + 1,
                    "image_id": image_id,
                    "category_id": inst.class_id,
                    "segmentation": coco_rle(inst.full_mask(h, w)),
                    "area": inst.area,
                    "bbox": [round(x0, 2), round(y0, 2), round(x1 - x0, 2), round(y1 - y0, 2)],
                    "score": round(inst.score, 5),
                    "iscrowd": 0,
                }
            )
        if overlays:
            name = path.stem + ".png"
            if name in used_names:  # same stem in two folders (--recursive)
                name = f"{path.stem}_{image_id}.png"
            used_names.add(name)
            cv2.imwrite(str(out_dir / name), cv2.cvtColor(draw_overlay(rgb, instances), cv2.COLOR_RGB2BGR))
        log.debug("%s: %d instances", path, len(instances))
    coco_path = out_dir / "masks.json"
    coco_path.write_text(json.dumps(coco))
    done = len(coco["images"])
    return OfflineSummary(done, len(coco["annotations"]), failed, total_ms / max(done, 1), coco_path)
