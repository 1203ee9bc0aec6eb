"""Training data as users bring it: an Ultralytics data.yaml, a YOLO-seg export folder, or COCO json.

Roboflow's "YOLOv8/YOLO11 segmentation" export (``data.yaml`` with ``../train/images`` paths) and CVAT's
"Ultralytics YOLO Segmentation" are Ultralytics datasets already. COCO exports (Roboflow's ``train/
_annotations.coco.json`` beside the images, per split; CVAT's ``annotations/instances_default.json`` with
``images/``) are converted once into a YOLO-seg folder under ``runs/data/`` (polygons kept; RLE masks traced
into polygons with OpenCV), and a data.yaml is written for them.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
from pathlib import Path

import numpy as np

from harvest_core.errors import ConfigError

__all__ = ["coco_to_yolo_seg", "prepare_data"]

LOG = logging.getLogger(__name__)
_SPLIT_NAMES = {"train": "train", "valid": "val", "val": "val", "test": "test"}


def _rle_polygons(seg: dict, h: int, w: int) -> list[np.ndarray]:
    import cv2
    from pycocotools import mask as mask_utils

    rle = mask_utils.frPyObjects(seg, h, w) if isinstance(seg.get("counts"), list) else seg
    m = mask_utils.decode(rle).astype(np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    return [c.reshape(-1, 2).astype(float) + 0.5 for c in contours if len(c) >= 3]


def _find_image(json_path: Path, file_name: str) -> Path | None:
    name = Path(file_name)
    for cand in (
        json_path.parent / name,
        json_path.parent / name.name,
        json_path.parent.parent / "images" / name,
        json_path.parent.parent / "images" / name.name,
        json_path.parent / "images" / name.name,
    ):
        if cand.is_file():
            return cand
    return None


def coco_to_yolo_seg(json_path: Path, out: Path, split: str) -> tuple[int, dict[int, str]]:
    """Write ``out/images/<split>`` and ``out/labels/<split>`` from one COCO file; return (images, names)."""
    doc = json.loads(Path(json_path).read_text())
    for key in ("images", "annotations", "categories"):
        if key not in doc:
            raise ValueError(f"{json_path}: not a COCO file (no '{key}')")
    # Roboflow adds a super-category 0 that no annotation uses; keep the categories that are used.
    used = sorted({a["category_id"] for a in doc["annotations"]})
    cats = {c["id"]: c["name"] for c in doc["categories"] if c["id"] in used}
    index = {cid: i for i, cid in enumerate(sorted(cats))}
    names = {index[cid]: cats[cid] for cid in sorted(cats)}
    by_image: dict[int, list[dict]] = {}
    for a in doc["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    (out / "images" / split).mkdir(parents=True, exist_ok=True)
    (out / "labels" / split).mkdir(parents=True, exist_ok=True)
    n = 0
    for img in doc["images"]:
        src = _find_image(Path(json_path), img["file_name"])
        if src is None:
            LOG.warning("%s: image %s not found; skipped", json_path, img["file_name"])
            continue
        w, h = float(img["width"]), float(img["height"])
        lines = []
        for a in by_image.get(img["id"], []):
            seg = a.get("segmentation")
            if isinstance(seg, list) and seg:
                polys = [np.array(s, float).reshape(-1, 2) for s in seg if len(s) >= 6]
            elif isinstance(seg, dict):
                polys = _rle_polygons(seg, int(h), int(w))
            else:
                x, y, bw, bh = a["bbox"]  # a box-only label: its rectangle as the polygon
                polys = [np.array([[x, y], [x + bw, y], [x + bw, y + bh], [x, y + bh]], float)]
            for p in polys:
                xy = np.clip(p / [w, h], 0.0, 1.0).reshape(-1)
                lines.append(f"{index[a['category_id']]} " + " ".join(f"{v:.6f}" for v in xy))
        stem = f"{Path(img['file_name']).stem}_{img['id']}"
        shutil.copy(src, out / "images" / split / f"{stem}{src.suffix}")
        (out / "labels" / split / f"{stem}.txt").write_text("\n".join(lines) + ("\n" if lines else ""))
        n += 1
    return n, names


def prepare_data(data: Path, cache_root: Path = Path("runs/data")) -> Path:
    """An Ultralytics data.yaml for ``data``: a yaml, a folder holding one, or COCO json (file or export folder)."""
    import yaml

    data = Path(data)
    if data.is_file() and data.suffix in (".yaml", ".yml"):
        return data
    if data.is_dir() and (data / "data.yaml").is_file():
        return data / "data.yaml"
    if data.is_file() and data.suffix == ".json":
        splits = {"train": data}
    elif data.is_dir():
        splits = {}
        for sub, split in _SPLIT_NAMES.items():
            found = sorted((data / sub).glob("*.json")) if (data / sub).is_dir() else []
            if found:
                splits[split] = found[0]
        if not splits:
            found = sorted(data.glob("annotations/*.json")) or sorted(data.glob("*.json"))
            if found:
                splits = {"train": found[0]}
    else:
        raise ConfigError("data", f"{data} does not exist")
    if "train" not in splits:
        raise ConfigError("data", f"{data} is neither a data.yaml, a YOLO export with data.yaml, nor a COCO export")
    digest = hashlib.sha256("".join(p.read_text() for p in splits.values()).encode()).hexdigest()[:12]
    out = cache_root / f"{data.stem}-{digest}"
    yaml_path = out / "data.yaml"
    if yaml_path.is_file():
        return yaml_path
    names: dict[int, str] = {}
    for split, path in splits.items():
        n, names = coco_to_yolo_seg(path, out, split)
        LOG.info("converted %s (%s): %d images -> %s", path, split, n, out / "images" / split)
    doc = {
        "path": str(out.resolve()),
        "train": "images/train",
        "val": "images/val" if "val" in splits else "images/train",
        "names": names,
    }
    if "test" in splits:
        doc["test"] = "images/test"
    yaml_path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return yaml_path
