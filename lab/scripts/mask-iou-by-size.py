#!/usr/bin/env python
"""Amodal mask IoU of segmentation models per ground-truth fruit, binned by fruit width and occlusion.

For each labelled fruit of a generated dataset's test split (COCO ``annotations_test.json``), the best IoU of any
predicted instance (``harvest_perception.segment.Segmenter``, the service's own decoding) with its amodal mask;
reported per bin as the median IoU and the share of fruits found at IoU >= 0.5. Used for docs/results.md ("The
close-range view"): the harvest camera's targets are 114-161 px wide, a size dataset v2's test set barely holds.

    python lab/scripts/mask-iou-by-size.py --data data/citrus-close gda=path/a.onnx b=path/b.onnx
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils
from tqdm import tqdm

WIDTH_BINS_PX = ((0, 40), (40, 70), (70, 100), (100, 10_000))
OCCLUSION_BINS = ((0.0, 0.5, "occlusion < 0.5"), (0.5, 1.01, "occlusion >= 0.5"))


def best_ious(root: Path, model: Path) -> np.ndarray:
    """Rows (amodal box width px, occlusion ratio, best IoU) for every labelled test fruit."""
    from harvest_perception.segment import Segmenter

    coco = json.loads((root / "annotations_test.json").read_text())
    by_image: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    seg = Segmenter(model)
    rows = []
    for im in tqdm(coco["images"], desc=model.name, unit="img"):
        h, w = im["height"], im["width"]
        rgb = cv2.cvtColor(cv2.imread(str(root / im["file_name"])), cv2.COLOR_BGR2RGB)
        preds = [inst.full_mask(h, w) for inst in seg.segment(rgb)]
        for a in by_image.get(im["id"], []):
            rle = a["segmentation"]
            if isinstance(rle, list):
                rle = mask_utils.merge(mask_utils.frPyObjects(rle, h, w))
            truth = mask_utils.decode(rle).astype(bool)
            best = 0.0
            for p in preds:
                inter = np.logical_and(p, truth).sum()
                if inter:
                    best = max(best, float(inter / np.logical_or(p, truth).sum()))
            rows.append((a["bbox"][2], a["occlusion_ratio"], best))
    return np.asarray(rows, dtype=float).reshape(-1, 3)


def table(results: dict[str, np.ndarray]) -> str:
    names = list(results)
    head = "| fruit width (px) | occlusion | fruits | " + " | ".join(f"{n}: median IoU / found" for n in names) + " |"
    lines = [head, "|" + "---|" * (3 + len(names))]
    for lo, hi in WIDTH_BINS_PX:
        for olo, ohi, label in OCCLUSION_BINS:
            sel = [(r[:, 0] >= lo) & (r[:, 0] < hi) & (r[:, 1] >= olo) & (r[:, 1] < ohi) for r in results.values()]
            n = int(sel[0].sum())
            if n == 0:
                continue
            cells = [
                f"{np.median(r[s, 2]):.3f} / {np.mean(r[s, 2] >= 0.5):.2f}"
                for r, s in zip(results.values(), sel, strict=True)
            ]
            span = f">= {lo}" if hi >= 10_000 else f"{lo}-{hi}"
            lines.append(f"| {span} | {label} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    logging.basicConfig(level=logging.WARNING)
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("models", nargs="+", metavar="NAME=MODEL.onnx", help="models to compare")
    p.add_argument(
        "--data", type=Path, default=Path("data/citrus-close"), help="generated dataset root (its test split)"
    )
    p.add_argument("--out", type=Path, default=None, help="also write the table (markdown) here")
    args = p.parse_args()
    results = {}
    for spec in args.models:
        name, sep, path = spec.partition("=")
        if not sep:
            p.error(f"expected NAME=MODEL.onnx, got {spec!r}")
        results[name] = best_ious(args.data, Path(path))
    text = table(results)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            f"Test split of `{args.data}`; command: `python lab/scripts/mask-iou-by-size.py`\n\n{text}\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
