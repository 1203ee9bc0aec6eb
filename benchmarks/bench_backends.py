"""Inference backends on the committed GDA model: OpenVINO f32 / bf16 / f16 against onnxruntime CPU (the
baseline), measured in the same run on the same input, with the largest output difference to the baseline.

    python benchmarks/bench_backends.py [--model PATH] [--runs 30] [--threads 2]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np

DEFAULT = Path(__file__).resolve().parents[1] / "services/perception/harvest_perception/models/gda-yolo11n.onnx"


def _time(model, x: np.ndarray, runs: int, warmup: int = 5) -> float:
    for _ in range(warmup):
        model.run(x)
    samples = []
    for _ in range(runs):
        t0 = time.perf_counter()
        model.run(x)
        samples.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(samples)


def main() -> int:
    from harvest_perception.model import OpenVINOModel, SegmentationModel

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", type=Path, default=DEFAULT)
    p.add_argument("--runs", type=int, default=30)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    base = SegmentationModel(args.model, intra_op_threads=args.threads)
    h, w = base.info.input_hw
    x = np.random.default_rng(0).random((1, 3, h, w), dtype=np.float32)
    ref_det, ref_proto = (a.copy() for a in base.run(x))
    rows = [("onnxruntime CPU f32", _time(base, x, args.runs), 0.0)]
    for prec in ("f32", "bf16", "f16"):
        try:
            m = OpenVINOModel(args.model, "CPU", prec, args.threads)
        except Exception as exc:  # a precision this CPU lacks
            print(f"openvino {prec}: not available ({exc})")
            continue
        det, proto = m.run(x)
        diff = float(max(np.max(np.abs(det - ref_det)), np.max(np.abs(proto - ref_proto))))
        rows.append((f"openvino CPU {prec}", _time(m, x, args.runs), diff))
    t0 = rows[0][1]
    print(
        f"{args.model.name}, {h}x{w}, {args.threads} threads, {args.runs} runs, batch 1 (max |output| {np.max(np.abs(ref_det)):.0f})"
    )
    print(f"{'backend':<22}{'median ms':>10}{'speed-up':>10}{'max |diff|':>12}")
    for name, ms, diff in rows:
        print(f"{name:<22}{ms:>10.2f}{t0 / ms:>10.2f}{diff:>12.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
