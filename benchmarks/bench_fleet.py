"""One shared perception service against N simulated cameras, and the message sizes and rates of a live stack.

    python benchmarks/bench_fleet.py [--n 1,2,3] [--rate 6] [--seconds 20] [--threads 2] [--model PATH]
    python benchmarks/bench_fleet.py --traffic tcp/127.0.0.1:7447 [--seconds 20]

Scaling (default): a router in this process; one ``harvest run perception`` process with ``camera_ids`` naming N
cameras of N robots (``fc0/wrist`` ... ), the backend that ``backend = "auto"`` picks here given to it by name
(so that every N runs the same path); N publisher threads, one per simulated camera, each sending a 640x480
RgbdFrame (the same synthetic scene, rgb8, 16-bit depth) at ``--rate`` Hz stamped with the wall clock; a
subscriber per robot on its masks. Per camera over ``--seconds`` (after a warm-up): masks/s, capture-to-masks
latency p50 / p99 (the masks' stamp is the frame's), frames sent and dropped (sent - masks; the service's own
``superseded`` count beside it). The fairness ratio is the slowest camera's masks/s over the fastest (goal
>= 0.9); the total masks/s of the service is compared with the offline rate of the same model and backend in
this process (Segmenter.run + to_message on the same frame; goal >= 0.9x).

Traffic (``--traffic ENDPOINT``): subscribes ``harvest/**`` on a running stack and prints, per stream (the robot
id replaced by ``*``), messages/s, mean and largest message bytes, and bytes/s: the figures behind the bandwidth
budget of docs/fleet.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import statistics
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests/perception"))
LOG = logging.getLogger("bench_fleet")
CAMERA = "wrist"


def _scene() -> tuple[np.ndarray, np.ndarray]:
    from seg_models import load_test_images, synthetic_scene

    imgs = [im for _, im in load_test_images(1, synthetic=False)]
    rgb = imgs[0] if imgs else synthetic_scene(480, 640, seed=0)
    import cv2

    rgb = cv2.resize(rgb, (640, 480))
    return rgb, np.full((480, 640), 800, np.uint16)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _pct(values: list[float], q: float) -> float:
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(round(q / 100 * (len(v) - 1))))]


def offline_rate(model, rgb: np.ndarray, seconds: float) -> tuple[float, dict[str, float]]:
    """Frames/s of Segmenter.run + to_message on ``rgb`` (one frame at a time), as the service does per frame,
    and the median ms of each stage (pre-processing, inference, post-processing)."""
    from harvest_perception.segment import MASK_CODECS, Segmenter, to_message

    seg = Segmenter(model)
    for _ in range(3):
        seg.run(rgb)
    n, t0 = 0, time.perf_counter()
    stages: dict[str, list[float]] = {"preprocess_ms": [], "inference_ms": [], "postprocess_ms": []}
    while time.perf_counter() - t0 < seconds:
        r = seg.run(rgb)
        to_message(r.instances, r.image_hw, "m", r.timings, MASK_CODECS["bitpack"]).SerializeToString()
        for k, v in stages.items():
            v.append(getattr(r.timings, k))
        n += 1
    return n / (time.perf_counter() - t0), {k: statistics.median(v) for k, v in stages.items()}


def run_scale(n: int, args, backend_sets: list[str], rgb, depth) -> dict:
    from harvest.v1 import camera_pb2, perception_pb2
    from harvest_core import keys
    from harvest_core.frames import encode_rgbd, intrinsics_msg
    from harvest_core.keys import Delivery
    from harvest_core.pubsub import TypedPublisher, TypedSubscriber
    from harvest_core.session import ZenohSettings, open_session
    from tests.helpers import query_health

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
    client = open_session(ZenohSettings(connect=[endpoint]))
    robots = [f"fc{i}" for i in range(n)]
    cams = ",".join(f"{r}/{CAMERA}" for r in robots)
    cmd = ["harvest", "run", "perception", "-e", endpoint, "--robot", "edge", "--threads", str(args.threads),
           "--set", f"camera_ids={cams}", "--set", "health_period_s=0.5", *backend_sets]  # fmt: skip
    if args.model:
        cmd += ["--model", str(args.model)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lat: dict[str, list[float]] = {r: [] for r in robots}
    masks_t: dict[str, list[float]] = {r: [] for r in robots}
    sent: dict[str, list[float]] = {r: [] for r in robots}
    measuring = threading.Event()
    stop = threading.Event()

    def on_masks(item, robot: str) -> None:
        if measuring.is_set():
            now = time.time_ns()
            lat[robot].append((now - item.message.header.stamp_ns) / 1e6)
            masks_t[robot].append(time.perf_counter())

    subs = [
        TypedSubscriber(
            client,
            keys.stream("masks").key(r),
            perception_pb2.InstanceMasks,
            Delivery.RELIABLE,
            on_message=lambda item, r=r: on_masks(item, r),
        )
        for r in robots
    ]
    intr = intrinsics_msg(640, 480, 600.0, 600.0, 320, 240)

    def camera(robot: str, phase: float) -> None:
        pub = TypedPublisher(client, keys.stream("rgbd").key(robot, CAMERA), camera_pb2.RgbdFrame, Delivery.LATEST)
        period, seq = 1.0 / args.rate, 0
        t_next = time.perf_counter() + phase * period
        while not stop.is_set():
            delay = t_next - time.perf_counter()
            if delay > 0:
                stop.wait(delay)
            t_next += period
            seq += 1
            pub.put(encode_rgbd(rgb, depth, intr, stamp_ns=time.time_ns(), seq=seq, robot_id=robot, camera_id=CAMERA))
            if measuring.is_set():
                sent[robot].append(time.perf_counter())
        pub.close()

    try:
        deadline = time.monotonic() + 120
        while query_health(client, "edge", "perception", timeout=1.0) is None:
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"perception did not start: {proc.stderr.read()[-2000:] if proc.stderr else ''}")
        threads = [threading.Thread(target=camera, args=(r, i / n), daemon=True) for i, r in enumerate(robots)]
        for th in threads:
            th.start()
        stop.wait(args.warmup)
        before = query_health(client, "edge", "perception", timeout=2.0)
        measuring.set()
        t0 = time.perf_counter()
        stop.wait(args.seconds)
        measuring.clear()
        span = time.perf_counter() - t0
        after = query_health(client, "edge", "perception", timeout=2.0)
    finally:
        stop.set()
        proc.terminate()
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
        for s in subs:
            s.close()
        client.close()
        router.close()

    def superseded(h, robot: str) -> int:
        key = keys.stream("rgbd").key(robot, CAMERA)
        return next((s.drop_reasons.get("superseded", 0) for s in h.streams if s.key == key), 0) if h else 0

    per = {}
    for r in robots:
        per[r] = {
            "masks_per_s": len(masks_t[r]) / span,
            "latency_p50_ms": _pct(lat[r], 50),
            "latency_p99_ms": _pct(lat[r], 99),
            "frames_sent": len(sent[r]),
            "frames_dropped": max(len(sent[r]) - len(masks_t[r]), 0),
            "superseded_by_service": superseded(after, r) - superseded(before, r),
        }
    rates = [p["masks_per_s"] for p in per.values()]
    return {
        "n": n,
        "cameras": per,
        "fairness": (min(rates) / max(rates)) if max(rates) > 0 else 0.0,
        "total_masks_per_s": sum(rates),
        "backend": after.info.get("backend", "") if after else "",
    }


def traffic(endpoint: str, seconds: float) -> dict:
    from harvest_core.session import ZenohSettings, open_session

    sizes: dict[str, list[int]] = defaultdict(list)
    lock = threading.Lock()

    def on_sample(sample) -> None:
        parts = str(sample.key_expr).split("/")
        if len(parts) > 1:
            parts[1] = "*"
        with lock:
            sizes["/".join(parts)].append(len(sample.payload))

    with open_session(ZenohSettings(connect=[endpoint])) as session:
        sub = session.declare_subscriber("harvest/**", on_sample)
        time.sleep(seconds)  # a measurement window, not a synchronisation
        sub.undeclare()
    out = {}
    for key, v in sorted(sizes.items()):
        out[key] = {
            "msgs_per_s": len(v) / seconds,
            "mean_bytes": statistics.fmean(v),
            "max_bytes": max(v),
            "bytes_per_s": sum(v) / seconds,
        }
    return out


def main() -> int:
    from harvest_core.cpu import bench_header

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--n", default="1,2,3", help="camera counts to run, comma-separated")
    p.add_argument("--rate", type=float, default=6.0, help="frames per second per camera")
    p.add_argument("--seconds", type=float, default=20.0, help="measurement window per N")
    p.add_argument("--warmup", type=float, default=4.0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--model", type=Path, default=None, help="ONNX model (default: the packaged one)")
    p.add_argument("--traffic", metavar="ENDPOINT", help="measure message sizes and rates on a running stack")
    p.add_argument("--json", type=Path, help="write the results here too")
    args = p.parse_args()
    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    if args.traffic:
        res = traffic(args.traffic, args.seconds)
        print(f"{'stream':<52}{'msgs/s':>9}{'mean B':>11}{'max B':>11}{'B/s':>13}")
        for key, r in res.items():
            print(
                f"{key:<52}{r['msgs_per_s']:>9.1f}{r['mean_bytes']:>11.0f}{r['max_bytes']:>11d}{r['bytes_per_s']:>13.0f}"
            )
        if args.json:
            args.json.write_text(json.dumps(res, indent=2))
        return 0

    from harvest_perception.autoselect import select_model
    from harvest_perception.config import PerceptionConfig

    model_path = args.model or PerceptionConfig().model_path
    model, choice = select_model(model_path, args.threads)
    c = choice.winner.candidate
    backend_sets = (
        ["--set", "backend=openvino", "--set", f"openvino_precision={c.precision}"]
        if c.runtime == "openvino"
        else ["--set", "backend=onnxruntime"]
        + (["--model", str(model.path)] if c.precision == "int8" else [])
        + ([] if c.device == "cpu" else ["--set", f"providers={c.device}"])
    )
    rgb, depth = _scene()
    print(f"backend {c.name} (auto's choice here), camera rate {args.rate:g} Hz, 640x480 rgb8 + depth16")
    results = []
    for n in [int(x) for x in args.n.split(",") if x]:
        # the offline rate right before each N: on a shared machine the load changes from minute to minute
        offline, stages = offline_rate(model, rgb, 8.0)
        print(
            f"offline {offline:.2f} frames/s (median ms: " + ", ".join(f"{k} {v:.1f}" for k, v in stages.items()) + ")"
        )
        r = run_scale(n, args, backend_sets, rgb, depth)
        r["offline_per_s"], r["offline_stage_ms"] = offline, stages
        r["total_vs_offline"] = r["total_masks_per_s"] / offline
        results.append(r)
        print(
            f"N={n}: total {r['total_masks_per_s']:.2f} masks/s = {r['total_vs_offline']:.2f}x offline, "
            f"fairness {r['fairness']:.2f}, load {os.getloadavg()[0]:.1f}"
        )
        for robot, pc in r["cameras"].items():
            print(
                f"    {robot}/{CAMERA}: {pc['masks_per_s']:.2f} masks/s, latency p50 {pc['latency_p50_ms']:.0f} ms "
                f"p99 {pc['latency_p99_ms']:.0f} ms, sent {pc['frames_sent']}, dropped {pc['frames_dropped']} "
                f"(service superseded {pc['superseded_by_service']})"
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    raise SystemExit(main())
