"""What the per-frame input size costs and saves: ``Segmenter.run`` at each input size of a dynamic-input model, as a
ratio to its default size, and the dynamic file against the same graph with its input fixed (the baseline).

    python benchmarks/bench_input_size.py [--model PATH] [--sizes 480 384 352 320 256] [--rounds 15] [--threads 2]

Both parts in one process on the same images, interleaved so that machine load hits every variant alike; medians
over ``--rounds`` x images. The fixed copy is the packaged file with its input dims set to the default size
(``onnx``, shapes re-inferred): same weights, same operators.
Images: simulator home views (``harvest_sim``) if installed, else synthetic 640x480 scenes.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests/perception"))
MODEL = REPO / "services/perception/harvest_perception/models/gda-yolo11n.onnx"
_GAP_S = 0.02


def _images(n: int) -> list[np.ndarray]:
    try:
        from seg_models import sim_images

        return [im for _, im in sim_images(n)]
    except ImportError:
        from seg_models import synthetic_scene

        return [synthetic_scene(480, 640, seed=i) for i in range(n)]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--model", type=Path, default=MODEL, help="a dynamic-input ONNX (default: the packaged GDA)")
    p.add_argument("--sizes", type=int, nargs="+", default=[480, 384, 352, 320, 256])
    p.add_argument("--rounds", type=int, default=15)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--images", type=int, default=3)
    args = p.parse_args(argv)

    from harvest_perception.segment import Segmenter

    dyn = Segmenter(args.model, intra_op_threads=args.threads)
    if not dyn.info.dynamic_input:
        print(f"{args.model} has a fixed input: export it with harvest export --dynamic", file=sys.stderr)
        return 2
    default = dyn.input_hw[0]
    with tempfile.TemporaryDirectory() as tmp:
        from seg_models import fixed_input_copy

        fixed = Segmenter(
            fixed_input_copy(args.model, dyn.input_hw, Path(tmp) / "fixed.onnx"), intra_op_threads=args.threads
        )
        images = _images(args.images)
        variants = [(f"fixed {default}", fixed, None)] + [(f"dynamic {s}", dyn, s) for s in args.sizes]
        for _, seg, size in variants:  # warm-up: each size's first call makes its IO binding
            for im in images[:2]:
                seg.run(im, size)
        total = {name: [] for name, _, _ in variants}
        infer = {name: [] for name, _, _ in variants}
        counts = {name: [] for name, _, _ in variants}
        for _ in range(args.rounds):
            for im in images:
                for name, seg, size in variants:
                    time.sleep(_GAP_S)
                    t0 = time.perf_counter()
                    r = seg.run(im, size)
                    total[name].append(time.perf_counter() - t0)
                    infer[name].append(r.timings.inference_ms)
                    counts[name].append(len(r.instances))
    base = statistics.median(total[f"fixed {default}"])
    ref = statistics.median(total[f"dynamic {default}"])
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(f"model {args.model.name}, {len(images)} images x {args.rounds} rounds, {args.threads} threads")
    print("| variant | end to end (ms) | inference (ms) | vs fixed | vs dynamic default | instances (mean) |")
    print("|---|---|---|---|---|---|")
    for name, _, _ in variants:
        t = statistics.median(total[name])
        print(
            f"| {name} | {t * 1e3:.1f} | {statistics.median(infer[name]):.1f} | {t / base:.2f} | {t / ref:.2f} | "
            f"{np.mean(counts[name]):.1f} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
