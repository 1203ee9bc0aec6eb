"""Inference latency of the committed amodal models on onnxruntime (CPU), as ratios to the YOLO11n baseline.

    python benchmarks/bench_model.py [--models-dir DIR] [--runs 50] [--threads 2]

Both models run in the same process on the same fixed input at their exported size; the baseline is
``yolo11n.onnx`` and every other model is reported as a latency ratio to it.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import time
from pathlib import Path

import numpy as np

LOG = logging.getLogger("bench_model")
DEFAULT_DIR = Path(__file__).resolve().parents[1] / "services/perception/harvest_perception/models"
BASELINE = "yolo11n"


def _session(path: Path, threads: int):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def bench(path: Path, runs: int, warmup: int, threads: int) -> dict[str, float]:
    session = _session(path, threads)
    meta = session.get_modelmeta().custom_metadata_map
    h, w = json.loads(meta["imgsz"])
    x = np.random.default_rng(0).random((1, 3, h, w), dtype=np.float32)
    name = session.get_inputs()[0].name
    for _ in range(warmup):
        session.run(None, {name: x})
    samples = []
    for _ in range(runs):
        t0 = time.perf_counter()
        session.run(None, {name: x})
        samples.append((time.perf_counter() - t0) * 1e3)
    return {"imgsz": h, "median_ms": statistics.median(samples), "p90_ms": float(np.percentile(samples, 90))}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models-dir", type=Path, default=DEFAULT_DIR)
    parser.add_argument("--runs", type=int, default=50)
    parser.add_argument("--warmup", type=int, default=5)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    models = sorted(args.models_dir.glob("*.onnx"))
    baseline = args.models_dir / f"{BASELINE}.onnx"
    if baseline not in models:
        LOG.error("baseline %s not found in %s", baseline.name, args.models_dir)
        return 1
    ordered = [baseline, *(m for m in models if m != baseline)]
    results = {p.stem: bench(p, args.runs, args.warmup, args.threads) for p in ordered}
    base = results[BASELINE]["median_ms"]
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(f"onnxruntime CPU, {args.threads} threads, {args.runs} runs, batch 1")
    print(f"{'model':<16}{'imgsz':>6}{'median ms':>12}{'p90 ms':>10}{'ratio':>8}")
    for name, r in results.items():
        print(f"{name:<16}{r['imgsz']:>6}{r['median_ms']:>12.2f}{r['p90_ms']:>10.2f}{r['median_ms'] / base:>8.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
