#!/usr/bin/env python3
"""Amodal mask AP@50 on a test set, split by how each fruit's peel looks: orange, yellow or green.

Issue 12's two must-shows pull apart: every render change that lifts the real-photo check (sunlit yellow-green
leaves, ripe peel) lowers dataset v2's test set, whose fruit run from green to orange while the photos label ripe
oranges only (docs/real-photo-check.md). This measures where a model's test-set score comes from: each labelled
fruit is put in a colour group by the median hue of its visible pixels in the frame (what the model sees, after
the render's lighting and white balance), and each group is scored by pycocotools' COCOeval with the other groups'
fruits marked crowd, so that a detection of one of them is neither a hit nor a false positive.

    python lab/scripts/eval-by-peel-colour.py --model installed=services/perception/harvest_perception/models/gda-yolo11n.onnx \\
        --model phase7=runs/sunlit-e3/gda-yolo11n.onnx -o runs/by-colour
    python lab/scripts/eval-by-peel-colour.py --data data/citrus-v2-eval --split test --edges 25,35 ...

Hue is OpenCV's (0-180, i.e. half degrees): below 25 (50 deg) orange, 25-35 yellow, 35 and over yellow-green to
green. Writes by_colour.{json,md}; the "all" row is the same COCOeval without groups (close to, not the same as,
`harvest eval`'s Ultralytics mAP, which interpolates the PR curve otherwise).
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import logging
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval
from tqdm import tqdm

LOG = logging.getLogger("eval-by-peel-colour")


def fruit_hues(coco: COCO, root: Path) -> dict[int, float]:
    """Median OpenCV hue of each annotation's visible pixels (``visible_segmentation``, as dataset v2 writes it)."""
    hues: dict[int, float] = {}
    for image_id in coco.getImgIds():
        info = coco.imgs[image_id]
        bgr = cv2.imread(str(root / info["file_name"]))
        if bgr is None:
            raise SystemExit(f"cannot read {root / info['file_name']}")
        hue = cv2.cvtColor(bgr, cv2.COLOR_BGR2HSV)[..., 0]
        for ann in coco.imgToAnns[image_id]:
            if "visible_segmentation" not in ann:
                raise SystemExit(f"annotation {ann['id']} has no visible_segmentation: not a harvest dataset")
            visible = mask_utils.decode(ann["visible_segmentation"]).astype(bool)
            hues[ann["id"]] = float(np.median(hue[visible])) if visible.any() else float("nan")
    return hues


def colour_groups(hues: dict[int, float], edges: tuple[float, float]) -> dict[str, set[int]]:
    lo, hi = edges
    groups: dict[str, set[int]] = {"orange": set(), "yellow": set(), "green": set()}
    for ann_id, h in hues.items():
        if np.isnan(h):
            continue  # no visible pixel: left in "all" only
        groups["orange" if h < lo else "yellow" if h < hi else "green"].add(ann_id)
    return groups


def predict(model: Path, coco: COCO, root: Path, conf: float) -> list[dict]:
    """COCO-format amodal mask detections of one ONNX model on every image (the service's Segmenter)."""
    from harvest_perception.segment import Segmenter, SegmentOptions

    segmenter = Segmenter(model, SegmentOptions(conf=conf, max_det=300))
    out = []
    for image_id in tqdm(coco.getImgIds(), desc=model.name, unit="img", leave=False):
        info = coco.imgs[image_id]
        rgb = cv2.cvtColor(cv2.imread(str(root / info["file_name"])), cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        for inst in segmenter.segment(rgb):
            rle = mask_utils.encode(np.asfortranarray(inst.full_mask(h, w).astype(np.uint8)))
            rle["counts"] = rle["counts"].decode()
            out.append({"image_id": image_id, "category_id": 1, "segmentation": rle, "score": float(inst.score)})
    return out


def ap50(gt: COCO, dets: list[dict], keep: set[int] | None) -> float:
    """Mask AP@50 with the annotations outside ``keep`` as crowd (ignored); ``keep`` None: all count."""
    data = copy.deepcopy(gt.dataset)
    for ann in data["annotations"]:
        ann["iscrowd"] = int(keep is not None and ann["id"] not in keep)
    with contextlib.redirect_stdout(io.StringIO()):  # pycocotools prints its progress
        g = COCO()
        g.dataset = data
        g.createIndex()
        d = g.loadRes(copy.deepcopy(dets)) if dets else COCO()
        ev = COCOeval(g, d, "segm")
        ev.params.maxDets = [300]
        ev.params.iouThrs = np.array([0.5])
        ev.evaluate()
        ev.accumulate()
    precision = ev.eval["precision"][0, :, 0, 0, -1]  # IoU 0.5, all recalls, class, area "all", 300 detections
    valid = precision[precision > -1]
    return float(valid.mean()) if valid.size else float("nan")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", action="append", required=True, metavar="NAME=ONNX", help="a model (repeat)")
    parser.add_argument("--data", type=Path, default=Path("data/citrus-v2-eval"), help="a harvest dataset folder")
    parser.add_argument("--split", default="test", help="its annotations_<split>.json (default test)")
    parser.add_argument("--edges", default="25,35", help="hue edges orange|yellow|green, OpenCV 0-180 (default 25,35)")
    parser.add_argument("--conf", type=float, default=0.001, help="detections kept down to this score")
    parser.add_argument("-o", "--out", type=Path, default=Path("runs/by-colour"), help="output folder")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname).1s %(name)s: %(message)s")
    models = {}
    for spec in args.model:
        name, sep, path = spec.partition("=")
        if not sep or not Path(path).is_file():
            parser.error(f"--model wants NAME=ONNX of an existing file, got {spec!r}")
        models[name] = Path(path)
    lo, hi = (float(x) for x in args.edges.split(","))
    if not 0 <= lo < hi <= 180:
        parser.error(f"--edges must be two increasing hues in [0, 180], got {args.edges!r}")
    ann_file = args.data / f"annotations_{args.split}.json"
    if not ann_file.is_file():
        parser.error(f"{ann_file} does not exist")
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(ann_file))
    groups = colour_groups(fruit_hues(gt, args.data), (lo, hi))
    sizes = {"all": len(gt.anns), **{k: len(v) for k, v in groups.items()}}
    LOG.info("fruits per colour group: %s", sizes)
    rows = {}
    for name, path in models.items():
        dets = predict(path, gt, args.data, args.conf)
        rows[name] = {"all": ap50(gt, dets, None), **{k: ap50(gt, dets, v) for k, v in groups.items()}}
        LOG.info("%s: %s", name, {k: round(v, 3) for k, v in rows[name].items()})
    args.out.mkdir(parents=True, exist_ok=True)
    result = {
        "data": str(ann_file),
        "edges_opencv_hue": [lo, hi],
        "fruits": sizes,
        "mask_ap50": rows,
        "models": {k: str(v) for k, v in models.items()},
    }
    (args.out / "by_colour.json").write_text(json.dumps(result, indent=2))
    head = (
        f"| model | all ({sizes['all']}) | orange, hue < {lo:g} ({sizes['orange']}) | yellow ({sizes['yellow']}) "
        f"| green, hue >= {hi:g} ({sizes['green']}) |"
    )
    lines = [head, "|---|---|---|---|---|"]
    lines += [
        f"| {n} | " + " | ".join(f"{r[k]:.3f}" for k in ("all", "orange", "yellow", "green")) + " |"
        for n, r in rows.items()
    ]
    (args.out / "by_colour.md").write_text(
        f"Amodal mask AP@50 by peel colour, {ann_file}\n\n" + "\n".join(lines) + "\n"
    )
    print("\n".join(lines))  # the table is the command's output
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
