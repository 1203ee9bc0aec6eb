"""Simulator benchmark: RGB-D frames/s of the sim service loop at 640x480 and images/s of the dataset
generator, each reported with its ratio to a same-run baseline (one plain MuJoCo RGB render of the same
scene through ``mujoco.Renderer``), so numbers from different machines compare.

    MUJOCO_GL=egl python benchmarks/bench_sim.py [--frames 30] [--images 10]
"""

from __future__ import annotations

import argparse
import logging
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

log = logging.getLogger("bench_sim")


def _baseline_render_s(scene, n: int) -> float:
    import mujoco

    r = mujoco.Renderer(scene.model, scene.intrinsics.height, scene.intrinsics.width)
    try:
        r.update_scene(scene.data, camera=scene.camera_name)
        r.render()
        t = time.perf_counter()
        for _ in range(n):
            r.update_scene(scene.data, camera=scene.camera_name)
            r.render()
        return (time.perf_counter() - t) / n
    finally:
        r.close()


def _service_frame_s(scene, n: int, fps: float = 15.0) -> tuple[float, float]:
    """One published frame: physics for 1/fps s, RGB + depth render, depth noise, protobuf encode."""
    try:
        from harvest.v1 import camera_pb2
    except ImportError:  # core not installed: time everything but the encode
        camera_pb2 = None
    steps = max(1, round(1.0 / fps / scene.timestep_s))
    scene.render_rgbd()
    t_render = 0.0
    t = time.perf_counter()
    for _ in range(n):
        scene.step(steps)
        t0 = time.perf_counter()
        rgb, depth, intr = scene.render_rgbd()
        t_render += time.perf_counter() - t0
        if camera_pb2 is not None:
            msg = camera_pb2.RgbdFrame(
                width=intr.width, height=intr.height, rgb=rgb.tobytes(), depth=depth.astype("<u2").tobytes()
            )
            msg.SerializeToString()
    return (time.perf_counter() - t) / n, t_render / n


def _dataset_image_s(n: int) -> float:
    from harvest_sim.dataset import DatasetConfig, DatasetGenerator

    with tempfile.TemporaryDirectory() as tmp:
        cfg = DatasetConfig(
            out_dir=Path(tmp), seed=1, n_train=n, n_val=0, n_test=0, views_per_tree=10, subset_crops_per_class=0
        )
        gen = DatasetGenerator(cfg, progress=False)
        t = time.perf_counter()
        gen.generate_split("train", n)
        return (time.perf_counter() - t) / n


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=30, help="service frames to time")
    parser.add_argument("--images", type=int, default=10, help="dataset images to time")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from harvest_sim.scene import HarvestScene

    with HarvestScene.from_seed(args.seed, occlusion_levels=["low", "medium", "high"]) as scene:
        base = _baseline_render_s(scene, max(5, args.frames // 3))
        frame, render = _service_frame_s(scene, args.frames)
        shadow_scene_frame = None
        scene._ensure_renderer()
        scene._renderer.shadows = True
        shadow_scene_frame, _ = _service_frame_s(scene, max(3, args.frames // 5))
    image = _dataset_image_s(args.images)
    w = 44
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(f"{'metric':<{w}} {'value':>12} {'ratio to baseline':>18}")
    print(f"{'baseline: mujoco.Renderer RGB 640x480 [ms]':<{w}} {1e3 * base:>12.1f} {1.0:>18.2f}")
    print(f"{'sim service RGB-D frame (15 fps pacing) [ms]':<{w}} {1e3 * frame:>12.1f} {frame / base:>18.2f}")
    print(f"{'  of which render + depth noise [ms]':<{w}} {1e3 * render:>12.1f} {render / base:>18.2f}")
    print(f"{'sim service frames/s (as fast as possible)':<{w}} {1 / frame:>12.1f} {base / frame:>18.2f}")
    print(f"{'  with shadows: frames/s':<{w}} {1 / shadow_scene_frame:>12.1f} {base / shadow_scene_frame:>18.2f}")
    print(f"{'dataset generator images/s':<{w}} {1 / image:>12.2f} {base / image:>18.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
