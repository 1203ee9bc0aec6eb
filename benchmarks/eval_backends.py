"""Accuracy of every inference backend and precision on the same data: amodal mask mAP@50 and mAP@50:95 with
pycocotools, through the service's own Segmenter (letterbox, NMS, mask decoding), on a dataset's test split and
its occlusion subsets. onnxruntime f32 is the reference; differences are what a precision costs. The int8 rows
run the quantised NAME.int8.onnx beside the model (``harvest export NAME.onnx --int8``) on onnxruntime and on
OpenVINO; they are left out, with a line saying so, when that file is missing.

    python benchmarks/eval_backends.py [--data data/citrus-amodal-v2] [--model PATH] [--threads 2] [--conf 0.01]
        [--sets test,high] [--precisions f32,bf16,f16,int8]

Kept fast enough for 2 cores: at most 100 instances per image (COCOeval scores only the 100 best anyway, so
mAP is unchanged) and a confidence floor of 0.01 (the PR curve below it adds almost nothing to AP: the
difference to 0.001 is measured once and printed in docs/perception.md).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import logging
from pathlib import Path

import numpy as np

log = logging.getLogger("eval_backends")

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_MODEL = ROOT / "services/perception/harvest_perception/models/gda-yolo11n.onnx"


def coco_map(segmenter, coco_json: Path) -> tuple[float, float]:
    import cv2
    from pycocotools import mask as mask_utils
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO(str(coco_json))
    results = []
    base = coco_json.parent
    for img in gt.dataset["images"]:
        bgr = cv2.imread(str(base / img["file_name"]))
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        h, w = rgb.shape[:2]
        for inst in segmenter.segment(rgb):
            rle = mask_utils.encode(np.asfortranarray(inst.full_mask(h, w).astype(np.uint8)))
            rle["counts"] = rle["counts"].decode()
            results.append({"image_id": img["id"], "category_id": 1, "segmentation": rle, "score": inst.score})
    if not results:
        return 0.0, 0.0
    with contextlib.redirect_stdout(io.StringIO()):
        dt = gt.loadRes(results)
        ev = COCOeval(gt, dt, "segm")
        ev.evaluate()
        ev.accumulate()
        ev.summarize()
    return float(ev.stats[1]), float(ev.stats[0])


def main() -> int:
    from harvest_perception.model import OpenVINOModel, SegmentationModel, int8_path
    from harvest_perception.segment import Segmenter, SegmentOptions

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=ROOT / "data/citrus-amodal-v2")
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--conf", type=float, default=0.01, help="confidence floor of the PR curve")
    p.add_argument("--sets", default="test,zero,low,medium,high", help="which sets (comma list)")
    p.add_argument("--precisions", default="f32,bf16,f16,int8", help="precisions to compare (int8: also onnxruntime)")
    p.add_argument("--out", type=Path, default=None, help="also write the table as JSON here")
    args = p.parse_args()
    sets = {"test": args.data / "annotations_test.json"}
    sets |= {lv: args.data / "occlusion" / lv / "annotations.json" for lv in ("zero", "low", "medium", "high")}
    wanted = [k.strip() for k in args.sets.split(",") if k.strip()]
    sets = {k: v for k, v in sets.items() if v.is_file() and k in wanted}
    if not sets:
        raise SystemExit(f"no COCO files under {args.data} (render it with `harvest dataset`)")
    opts = SegmentOptions(conf=args.conf, max_det=100)  # COCOeval's maxDets
    backends = {"onnxruntime f32": lambda: SegmentationModel(args.model, intra_op_threads=args.threads)}
    precisions = [q.strip() for q in args.precisions.split(",") if q.strip()]
    int8 = int8_path(args.model)
    if "int8" in precisions and not int8.is_file():
        log.warning("no %s: int8 rows left out (make it with harvest export %s --int8)", int8.name, args.model)
        precisions.remove("int8")
    if "int8" in precisions:
        backends["onnxruntime int8"] = lambda: SegmentationModel(int8, intra_op_threads=args.threads)
    for prec in precisions:
        backends[f"openvino {prec}"] = lambda prec=prec: OpenVINOModel(args.model, "CPU", prec, args.threads)
    table = {}
    for name, make in backends.items():
        seg = Segmenter(make(), opts)
        table[name] = {k: coco_map(seg, v) for k, v in sets.items()}
        log.info("%s: %s", name, {k: f"{v[0]:.3f}/{v[1]:.3f}" for k, v in table[name].items()})
    ref = table["onnxruntime f32"]
    print(f"{args.model.name} on {args.data.name}: amodal mask mAP@50 / mAP@50:95 (pycocotools, conf {args.conf})")
    print(f"{'backend':<18}" + "".join(f"{k:>16}" for k in sets))
    for name, row in table.items():
        cells = "".join(f"{row[k][0]:>8.3f}/{row[k][1]:.3f}" for k in sets)
        print(f"{name:<18}{cells}")
    worst = max(abs(row[k][i] - ref[k][i]) for row in table.values() for k in sets for i in (0, 1))
    print(f"largest difference to onnxruntime f32: {worst:.3f}")
    if args.out:
        args.out.write_text(json.dumps(table, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
