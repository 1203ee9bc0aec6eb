"""Camera service benchmark: a 640x480 @ 30 fps D415 stand-in (pyrealsense2 software device) read three ways.

baseline = frames out of librealsense's syncer only (what any pyrealsense2 program pays); source = our
RealSenseSource.read (align depth to colour, copy, depth to mm, stamp); frame = source + encode_rgbd (the
message ``harvest run camera`` publishes). Prints frames/s (the device runs at 30: the question is whether
we keep up), framesets skipped because a newer one was already queued, and process CPU time per frame
(the injecting thread included, so the baseline is not zero), with ratios to the baseline.

    python benchmarks/bench_camera.py [--seconds 4] [--width 640 --height 480 --fps 30]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from harvest_camera.config import CameraConfig  # noqa: E402
from harvest_camera.realsense import RealSenseSource  # noqa: E402
from harvest_core.frames import encode_rgbd  # noqa: E402
from tests.camera.virtual_realsense import VirtualRealSense  # noqa: E402


def measure(kind: str, cam: VirtualRealSense, cfg: CameraConfig, seconds: float) -> dict:
    src = RealSenseSource(cfg, devices=cam.devices)
    src.open()
    try:
        src.read(2.0)  # warm up
        n, cpu0, t0 = 0, time.process_time(), time.monotonic()
        first, discarded0 = cam.injected, src.discarded
        while time.monotonic() - t0 < seconds:
            if kind == "baseline":
                fs = src._wait(2.0)
                fs.get_depth_frame().get_data(), fs.get_color_frame().get_data()
            else:
                cap = src.read(2.0)
                if kind == "frame":
                    encode_rgbd(cap.rgb, cap.depth_mm, cap.intrinsics.to_msg(), cap.stamp_ns, n, "bench", "wrist")
            n += 1
        wall, cpu = time.monotonic() - t0, time.process_time() - cpu0
        return {
            "fps": n / wall,
            "device_fps": (cam.injected - first) / wall,
            "skipped_per_s": (src.discarded - discarded0) / wall,  # newest wins: older queued framesets skipped
            "cpu_ms_per_frame": 1e3 * cpu / n,
        }
    finally:
        src.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--height", type=int, default=480)
    ap.add_argument("--fps", type=int, default=30)
    args = ap.parse_args()
    cam = VirtualRealSense(fps=args.fps, width=args.width, height=args.height)
    cfg = CameraConfig(width=args.width, height=args.height, fps=args.fps)
    try:
        res = {k: measure(k, cam, cfg, args.seconds) for k in ("baseline", "source", "frame")}
    finally:
        cam.close()
    base = res["baseline"]
    for k, r in res.items():
        print(
            f"{k:<9} {r['fps']:6.1f} frames/s (device {r['device_fps']:.1f}, skipped {r['skipped_per_s']:.1f}/s)"
            f"  {r['cpu_ms_per_frame']:6.2f} ms CPU/frame"
            f"  x{r['cpu_ms_per_frame'] / base['cpu_ms_per_frame']:.2f} CPU of baseline"
        )
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(json.dumps({k: {m: round(v, 2) for m, v in r.items()} for k, r in res.items()}))


if __name__ == "__main__":
    main()
