"""Localiser cost per instance, as ratios to the paper strategy measured in the same run.

    python benchmarks/bench_localiser.py [--runs 200] [--radius-px 70] [--json]

One analytic fruit (a sphere of the given image radius, 60 % hidden by a leaf, D415-like noise and holes) in a
640x480 frame, localised end to end by ``localise_instance`` (EDT picking pixel, depth strategy, chain to the
base frame), plus the stages on their own: mask decode, EDT argmax, cone fit, pinocchio FK. The baseline is the
paper strategy's whole per-instance pipeline; every other line is a ratio to it.
"""

from __future__ import annotations

import argparse
import json
import logging
import statistics
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))  # tests.localiser.synthetic: the analytic scene the unit tests use

LOG = logging.getLogger("bench_localiser")


def timed(fn, runs: int, warmup: int = 10) -> dict[str, float]:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        samples.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(samples), "p90_ms": float(np.percentile(samples, 90))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--radius-px", type=float, default=70.0, help="fruit radius in the image (70 px ~ 40 mm at 0.29 m)")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")

    from harvest_core.masks import decode_crop, encode_mask
    from harvest_localiser.config import LocalisationConfig
    from harvest_localiser.depth import fit_cone
    from harvest_localiser.kinematics import HandKinematics
    from harvest_localiser.localise import localise_instance, mask_crop
    from harvest_localiser.picking import picking_pixel_crop
    from tests.localiser.synthetic import CAM, sphere_scene

    z = 0.29
    radius_m = args.radius_px * z / CAM.fx
    scene = sphere_scene(
        centre=(0.0, 0.0, z + radius_m),
        radius=radius_m,
        leaf_z=z - 0.03,
        leaf_cover_u=CAM.cx + 0.2 * args.radius_px,
        noise_mm=0.5,
        holes=0.02,
    )
    msg = encode_mask(scene.amodal)
    crop = mask_crop(msg, CAM.width, CAM.height)
    kin = HandKinematics()
    q = np.array([0.0, -1.1373, 0.0, -2.9926, 0.0, 3.4261, 0.7853])
    cfg = LocalisationConfig()
    t_base_camera = kin.t_base_hand(q) @ cfg.hand_eye.t_hand_camera
    pick = picking_pixel_crop(crop.crop, crop.x0, crop.y0, (crop.width, crop.height))

    def pipeline(strategy: str):
        return lambda: localise_instance(
            mask_crop(msg, CAM.width, CAM.height),
            scene.depth_mm,
            CAM,
            kin.t_base_hand(q) @ cfg.hand_eye.t_hand_camera,
            cfg,
            strategy=strategy,
        )

    rows = {
        "instance, paper strategy (baseline)": timed(pipeline("paper"), args.runs),
        "instance, robust strategy": timed(pipeline("robust"), args.runs),
        "  mask decode (bit-packed crop)": timed(lambda: decode_crop(msg), args.runs),
        "  EDT picking pixel (eq. 12)": timed(
            lambda: picking_pixel_crop(crop.crop, crop.x0, crop.y0, (640, 480)), args.runs
        ),
        "  cone fit (robust)": timed(lambda: fit_cone(crop, CAM), args.runs),
        "  pinocchio FK + hand-eye": timed(lambda: kin.t_base_hand(q) @ cfg.hand_eye.t_hand_camera, args.runs),
    }
    del t_base_camera, pick
    base = rows["instance, paper strategy (baseline)"]["median_ms"]
    out = {name: {**r, "ratio": r["median_ms"] / base} for name, r in rows.items()}
    info = {"mask_px": crop.area_px, "radius_px": args.radius_px, "runs": args.runs}
    if args.json:
        print(json.dumps({"setup": info, "results": out}, indent=2))
        return 0
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(
        f"localiser per instance: {info['mask_px']} px amodal mask (radius {args.radius_px:.0f} px), {args.runs} runs"
    )
    print(f"{'stage':42s} {'median ms':>10s} {'p90 ms':>8s} {'x paper':>8s}")
    for name, r in out.items():
        print(f"{name:42s} {r['median_ms']:10.3f} {r['p90_ms']:8.3f} {r['ratio']:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
