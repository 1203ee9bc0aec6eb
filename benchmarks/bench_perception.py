"""Perception runtime speed: raw onnxruntime vs our end-to-end pipeline vs Ultralytics' predict, and service frames/s.

    python benchmarks/bench_perception.py [--sizes 320 640] [--rounds 20] [--threads 2] [--model PATH ...]
                                          [--service-seconds 20] [--no-service]

Part 1, per input size, in one process on the same ONNX file and the same images (interleaved, so machine load
hits all three alike), medians over ``--rounds`` x images:
  raw         onnxruntime ``session.run`` on the prepared input tensor (a plain session, same thread count)
  ours        decoded RGB frame in -> ``Segmenter.run`` -> ``to_message`` -> serialized InstanceMasks out
  ultralytics ``YOLO(model.onnx).predict(bgr, retina_masks=True)``, the same masks in the source frame
and the ratios ours/raw (our overhead), ultralytics/ours (our speed-up), and non-ort: within each of our calls, the
time outside onnxruntime over the time inside it (the overhead without the call-to-call noise of a shared CPU).
Models: ``--model`` files at their own input size, else a YOLO11n-seg built from YAML and exported at each size
(untrained weights: the compute is that of the real model; the head is calibrated so that some anchors pass the
threshold, ``--keep-fraction``, so NMS and masks do real work; see tests/perception/seg_models.py).
Images: the dataset's test split (data/citrus-amodal/images/test) if present, else synthetic 640x480 scenes.

Part 2: the service fed through Zenoh at 640x480: a router, ``harvest run sim`` (the MuJoCo simulator) when it is
installed, else (``--source replay``) a publisher process replaying the images as RgbdFrames at ``--frame-rate``;
``harvest run perception`` as its own process, pipelined and then sequential (``--service-modes``); masks/s
measured by a subscriber, with the service's own counters (superseded frames). Reported as a ratio to the same
model's offline end-to-end rate from part 1 (the goal of issue 19: >= 0.9 fed by replay at 30 Hz).
"""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests/perception"))  # the test suite's offline model export and images

LOG = logging.getLogger("bench_perception")
_GAP_S = 0.05


def _images(n: int) -> list[np.ndarray]:
    from seg_models import load_test_images, synthetic_scene

    imgs = [im for _, im in load_test_images(n, synthetic=False)]
    return imgs or [synthetic_scene(480, 640, seed=i) for i in range(n)]


def _median_ms(samples: list[float]) -> float:
    return statistics.median(samples) * 1e3


def bench_model(path: Path, images: list[np.ndarray], rounds: int, threads: int, conf: float) -> dict:
    import cv2
    import torch

    from harvest_perception.segment import Segmenter, SegmentOptions, to_message

    torch.set_num_threads(max(threads, 1))
    opts = SegmentOptions(conf=conf)
    seg = Segmenter(path, opts, intra_op_threads=threads)
    raw_session = seg.model.session  # the baseline: the very same session, called the plain way
    input_name = raw_session.get_inputs()[0].name
    from ultralytics import YOLO

    yolo = YOLO(str(path), task="segment")
    tensors = [seg.new_letterbox()(im)[0].copy() for im in images]
    bgrs = [cv2.cvtColor(im, cv2.COLOR_RGB2BGR) for im in images]
    for im, x, bgr in zip(images[:2], tensors[:2], bgrs[:2], strict=False):  # warm-up
        raw_session.run(None, {input_name: x})
        seg.run(im)
        yolo.predict(bgr, conf=conf, retina_masks=True, rect=False, imgsz=list(seg.input_hw), verbose=False)
    raw, ours, ultra, stages, counts, outside = [], [], [], [], [], []
    for _ in range(rounds):
        for im, x, bgr in zip(images, tensors, bgrs, strict=True):
            # A pause before each timed call lets the previous call's spinning worker threads (onnxruntime's,
            # torch's) go idle, so no measurement pays for another's spin-wait.
            time.sleep(_GAP_S)
            t0 = time.perf_counter()
            raw_session.run(None, {input_name: x})
            raw.append(time.perf_counter() - t0)
            time.sleep(_GAP_S)
            t0 = time.perf_counter()
            result = seg.run(im)
            to_message(result.instances, result.image_hw, seg.info.model_id, result.timings).SerializeToString()
            ours.append(time.perf_counter() - t0)
            outside.append(ours[-1] * 1e3 / result.timings.inference_ms - 1)
            time.sleep(_GAP_S)
            t0 = time.perf_counter()
            yolo.predict(bgr, conf=conf, retina_masks=True, rect=False, imgsz=list(seg.input_hw), verbose=False)
            ultra.append(time.perf_counter() - t0)
            stages.append(result.timings)
            counts.append(len(result.instances))
    out = {
        "model": path.name,
        "imgsz": "x".join(map(str, seg.info.input_hw)),
        "raw_ms": _median_ms(raw),
        "ours_ms": _median_ms(ours),
        "ultra_ms": _median_ms(ultra),
        "pre_ms": statistics.median(t.preprocess_ms for t in stages),
        "inf_ms": statistics.median(t.inference_ms for t in stages),
        "post_ms": statistics.median(t.postprocess_ms for t in stages),
        "instances": statistics.mean(counts),
    }
    out["overhead"] = out["ours_ms"] / out["raw_ms"] - 1
    # the same ratio within each call (everything but onnxruntime / onnxruntime): immune to load changes between calls
    out["outside_inference"] = statistics.median(outside)
    out["speedup"] = out["ultra_ms"] / out["ours_ms"]
    return out


def print_table(rows: list[dict]) -> None:
    print(
        f"\n{'model':<38} {'input':>7} {'inst/img':>8} {'raw ort':>8} {'ours e2e':>9} {'ultralytics':>11} "
        f"{'ours/raw':>9} {'ultra/ours':>10} {'non-ort':>8}   ours: pre / inf / post (ms)"
    )
    for r in rows:
        print(
            f"{r['model']:<38} {r['imgsz']:>7} {r['instances']:>8.1f} {r['raw_ms']:>6.1f}ms {r['ours_ms']:>7.1f}ms "
            f"{r['ultra_ms']:>9.1f}ms {r['overhead'] * 100:>+8.1f}% {r['speedup']:>9.2f}x "
            f"{r['outside_inference'] * 100:>+7.1f}%   "
            f"{r['pre_ms']:.2f} / {r['inf_ms']:.1f} / {r['post_ms']:.2f}"
        )


# ---- part 2: the service over Zenoh -------------------------------------------------------------------------
PUBLISHER = """
import sys, time
import numpy as np
sys.path.insert(0, {tests!r})
from harvest_core.frames import intrinsics_msg, rgbd_payload
from harvest_core.keys import Delivery, stream
from harvest_core.pubsub import TypedPublisher
from harvest_core.session import ZenohSettings, open_session
from harvest.v1 import camera_pb2
from seg_models import load_test_images, synthetic_scene
imgs = [im for _, im in load_test_images(8, synthetic=False) if im.shape[:2] == (480, 640)]
imgs = imgs or [synthetic_scene(480, 640, i) for i in range(8)]
s = open_session(ZenohSettings(connect=[{endpoint!r}]))
pub = TypedPublisher(s, stream("rgbd").key({robot!r}, "wrist"), camera_pb2.RgbdFrame, Delivery.LATEST)
depth = np.full((480, 640), 900, np.uint16)
intr = intrinsics_msg(640, 480, 600.0, 600.0, 320.0, 240.0)
period, seq, t_next = 1.0 / {rate}, 0, time.monotonic()
while True:
    rgb = imgs[seq % len(imgs)]
    pub.put_bytes(rgbd_payload(rgb, depth, intr, time.time_ns(), seq, {robot!r}, "wrist"))
    seq += 1
    t_next += period
    time.sleep(max(0.0, t_next - time.monotonic()))
"""


def bench_service(
    model: Path, seconds: float, threads: int, frame_rate: float, source_kind: str = "auto", pipelined: bool = True
) -> dict:
    import socket

    from harvest.v1 import health_pb2, perception_pb2
    from harvest_core import keys
    from harvest_core.keys import Delivery
    from harvest_core.pubsub import TypedSubscriber
    from harvest_core.session import ZenohSettings, open_session

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    robot = "bench"
    router = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
    harvest = shutil.which("harvest") or str(Path(sys.executable).with_name("harvest"))
    common = ["-e", endpoint, "--robot", robot, "--log-level", "WARNING"]
    have_sim = subprocess.run([harvest, "run", "sim", "--help"], capture_output=True).returncode == 0
    if source_kind == "sim" and not have_sim:
        raise RuntimeError("harvest run sim is not installed (pip install ./services/sim)")
    if have_sim and source_kind != "replay":
        source = ["harvest run sim", [harvest, "run", "sim", *common, "--frame-rate", str(frame_rate)]]
    else:
        code = PUBLISHER.format(tests=str(REPO / "tests/perception"), endpoint=endpoint, robot=robot, rate=frame_rate)
        source = ["replay publisher", [sys.executable, "-c", code]]
    env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    procs = [
        subprocess.Popen(source[1], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True),
        subprocess.Popen(
            [harvest, "run", "perception", *common, "--model", str(model), "--threads", str(threads)]
            + ["--set", f"pipelined={str(pipelined).lower()}"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        ),
    ]
    client = open_session(ZenohSettings(connect=[endpoint]))
    arrivals: list[float] = []
    sizes: set[tuple[int, int]] = set()
    lock = threading.Lock()

    def on_masks(item) -> None:
        with lock:
            arrivals.append(time.monotonic())
            sizes.add((item.message.image_width, item.message.image_height))

    sub = TypedSubscriber(
        client, keys.stream("masks").key(robot), perception_pb2.InstanceMasks, Delivery.RELIABLE, on_message=on_masks
    )

    def health(service: str):
        for reply in client.get(keys.health_key(robot, service), timeout=2.0):
            if reply.ok is not None:
                return health_pb2.Health.FromString(reply.ok.payload.to_bytes())
        return None

    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and len(arrivals) < 3:  # model load, sim start-up (MuJoCo), first masks
            dead = [p for p in procs if p.poll() is not None]
            if dead:  # only the exited ones' stderr: reading a live process's pipe would wait for ever
                raise RuntimeError("a process exited: " + " | ".join((p.stderr.read() or "")[-800:] for p in dead))
            time.sleep(0.2)
        if len(arrivals) < 3:
            raise RuntimeError("no masks within 180 s")
        h0 = health("perception")
        t0 = time.monotonic()
        n0 = len(arrivals)
        time.sleep(seconds)
        with lock:
            n = len(arrivals) - n0
        span = time.monotonic() - t0
        h1 = health("perception")
        rgbd = keys.stream("rgbd").key(robot, "wrist")
        s0 = next(s for s in h0.streams if s.key == rgbd)
        s1 = next(s for s in h1.streams if s.key == rgbd)
        received = s1.received - s0.received
        return {
            "pipelined": pipelined,
            "source": source[0],
            "frame_sizes": sorted(sizes),
            "masks_per_s": n / span,
            "frames_per_s_in": received / span,
            "superseded_frac": (s1.drop_reasons.get("superseded", 0) - s0.drop_reasons.get("superseded", 0))
            / max(received, 1),
            "latency_ms": float(h1.info.get("latency_ms_mean_last100", "nan")),
        }
    finally:
        sub.close()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
        client.close()
        router.close()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[320, 640], help="export sizes (without --model)")
    parser.add_argument("--model", type=Path, action="append", help="ONNX file(s) to benchmark instead of exports")
    parser.add_argument("--images", type=int, default=4)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads (raw and ours)")
    parser.add_argument("--conf", type=float, default=0.25)
    parser.add_argument("--keep-fraction", type=float, default=0.003, help="calibration of the exported head")
    parser.add_argument("--service-seconds", type=float, default=20.0)
    parser.add_argument("--frame-rate", type=float, default=30.0, help="frames/s the source offers the service")
    parser.add_argument(
        "--source", choices=["auto", "sim", "replay"], default="auto", help="frame source (auto: sim if installed)"
    )
    parser.add_argument("--no-service", action="store_true")
    parser.add_argument(
        "--service-modes",
        default="pipelined,sequential",
        help="perception service modes to measure, one after the other in this run (comma list)",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from seg_models import Variant, export_variant

    models = args.model or [export_variant(Variant(imgsz=(s, s), keep_fraction=args.keep_fraction)) for s in args.sizes]
    images = _images(args.images)
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(
        f"{len(images)} images of {images[0].shape[1]}x{images[0].shape[0]}, {args.rounds} rounds, {args.threads} threads"
    )
    rows = [bench_model(m, images, args.rounds, args.threads, args.conf) for m in models]
    print_table(rows)
    if not args.no_service:
        row = max(rows, key=lambda r: int(r["imgsz"].split("x")[0]))
        model = next(m for m in models if m.name == row["model"])
        offline_fps = 1e3 / row["ours_ms"]
        for mode in [m.strip() for m in args.service_modes.split(",") if m.strip()]:
            if mode not in ("pipelined", "sequential"):
                parser.error(f"--service-modes: '{mode}' is not pipelined or sequential")
            svc = bench_service(
                model, args.service_seconds, args.threads, args.frame_rate, args.source, mode == "pipelined"
            )
            print(
                f"\nservice, {mode} ({svc['source']} at {args.frame_rate:g} frames/s offered, frames "
                f"{', '.join(f'{w}x{h}' for w, h in svc['frame_sizes'])}, model {row['imgsz']}): "
                f"{svc['masks_per_s']:.2f} masks/s from {svc['frames_per_s_in']:.1f} frames/s received, "
                f"{svc['superseded_frac'] * 100:.0f}% superseded, mean latency {svc['latency_ms']:.1f} ms; "
                f"{svc['masks_per_s'] / offline_fps:.2f}x the offline end-to-end rate ({offline_fps:.2f}/s)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
