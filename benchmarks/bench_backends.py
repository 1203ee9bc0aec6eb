"""Inference backends on a committed model: OpenVINO f32 / bf16 / f16 / int8 and onnxruntime int8 against
onnxruntime CPU f32 (the baseline), measured in the same run on the same input (a dataset test image when
``--image`` is given or the dataset is rendered, else a fixed random tensor), with the largest output difference
to the baseline. The int8 rows run ``NAME.int8.onnx`` beside the model (``harvest export NAME.onnx --int8``).

Runs are interleaved (one inference of each backend per round, ``--runs`` rounds) so that the load of a shared
machine falls on every backend alike; the ratio to the baseline is the median of the per-round ratios. When the
dataset is rendered, each backend's amodal mask mAP@50 on its test split (pycocotools, through the service's
Segmenter, as ``eval_backends.py``) is printed beside its speed, with the difference to the baseline: the issue-19
goal is >= 2.5x at <= 1 point of mAP@50 lost.

    python benchmarks/bench_backends.py [--model PATH] [--runs 30] [--threads 2] [--image PATH] [--no-accuracy]
"""

from __future__ import annotations

import argparse
import logging
import os
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT / "services/perception/harvest_perception/models/gda-yolo11n.onnx"
TEST_IMAGES = ROOT / "data/citrus-amodal-v2/images/test"
log = logging.getLogger("bench_backends")


def _input(hw: tuple[int, int], image: Path | None) -> tuple[np.ndarray, str]:
    import cv2

    from harvest_perception.preprocess import Letterbox

    if image is None and TEST_IMAGES.is_dir():
        image = min(TEST_IMAGES.glob("*.jpg"), default=None)
    if image is None:
        return np.random.default_rng(0).random((1, 3, *hw), dtype=np.float32), "random input"
    rgb = cv2.cvtColor(cv2.imread(str(image)), cv2.COLOR_BGR2RGB)
    return Letterbox(hw)(rgb)[0].copy(), image.name


def main() -> int:
    from harvest_perception.errors import ModelLoadError
    from harvest_perception.model import OpenVINOModel, SegmentationModel, int8_path

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, default=DEFAULT)
    p.add_argument("--runs", type=int, default=30)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--image", type=Path, default=None, help="input image (default: the first dataset test image)")
    p.add_argument("--no-accuracy", action="store_true", help="speed only (no mAP@50 on the dataset's test split)")
    args = p.parse_args()
    base = SegmentationModel(args.model, intra_op_threads=args.threads)
    x, source = _input(base.info.input_hw, args.image)
    ref_det, ref_proto = (a.copy() for a in base.run(x))
    models = {"onnxruntime CPU f32": base}
    makers = {
        f"openvino CPU {q}": (lambda q=q: OpenVINOModel(args.model, "CPU", q, args.threads))
        for q in ("f32", "bf16", "f16")
    }
    if int8_path(args.model).is_file():
        makers["onnxruntime CPU int8"] = lambda: SegmentationModel(int8_path(args.model), intra_op_threads=args.threads)
        makers["openvino CPU int8"] = lambda: OpenVINOModel(args.model, "CPU", "int8", args.threads)
    else:
        log.warning("no %s: int8 rows left out", int8_path(args.model).name)
    for name, make in makers.items():
        try:
            models[name] = make()
        except ModelLoadError as exc:  # a precision this CPU lacks
            log.warning("%s: not available (%s)", name, exc)
    diffs = {}
    for name, m in models.items():
        det, proto = m.run(x)
        diffs[name] = float(max(np.max(np.abs(det - ref_det)), np.max(np.abs(proto - ref_proto))))
        for _ in range(args.warmup):
            m.run(x)
    samples: dict[str, list[float]] = {name: [] for name in models}
    for _ in range(args.runs):
        for name, m in models.items():
            t0 = time.perf_counter()
            m.run(x)
            samples[name].append((time.perf_counter() - t0) * 1e3)
    t0s = samples["onnxruntime CPU f32"]
    h, w = base.info.input_hw
    load = "/".join(f"{v:.1f}" for v in os.getloadavg())
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(
        f"{args.model.name}, {h}x{w}, {source}, {args.threads} threads, {args.runs} interleaved rounds, batch 1, "
        f"load average {load} (max |output| {np.max(np.abs(ref_det)):.0f})"
    )
    maps = {} if args.no_accuracy else _test_map(models)
    head = f"{'backend':<22}{'median ms':>10}{'speed-up':>10}{'max |diff|':>12}"
    print(head + (f"{'test mAP@50':>13}{'delta':>8}" if maps else "") + "  cpu")
    from harvest_core.cpu import read_cpu

    cpu_tag = read_cpu().tag()
    for name, ms in samples.items():
        ratio = statistics.median(a / b for a, b in zip(t0s, ms, strict=True))
        row = f"{name:<22}{statistics.median(ms):>10.2f}{ratio:>10.2f}{diffs[name]:>12.4f}"
        if maps:
            row += f"{maps[name]:>13.3f}{maps[name] - maps['onnxruntime CPU f32']:>+8.3f}"
        print(f"{row}  {cpu_tag}")
    return 0


def _test_map(models: dict) -> dict[str, float]:
    """Amodal mask mAP@50 of each backend on the dataset's test split (empty when it is not rendered)."""
    coco = TEST_IMAGES.parents[1] / "annotations_test.json"
    if not coco.is_file():
        log.warning("no %s: speed only (render the dataset with `harvest dataset`)", coco)
        return {}
    from eval_backends import coco_map  # the same evaluation as benchmarks/eval_backends.py

    from harvest_perception.segment import Segmenter, SegmentOptions

    opts = SegmentOptions(conf=0.01, max_det=100)  # as eval_backends: COCOeval's maxDets, the PR curve's floor
    return {name: coco_map(Segmenter(m, opts), coco)[0] for name, m in models.items()}


if __name__ == "__main__":
    raise SystemExit(main())
