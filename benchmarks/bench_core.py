"""Zenoh spine benchmark: 1.5 MB RGB-D frames between two processes, our typed stream vs raw Zenoh bytes.

Both paths run in the same invocation over the same router: raw = ``session.put`` of the same 1.5 MB of bytes
and a plain subscriber; ours = ``encode_rgbd`` -> TypedPublisher -> TypedSubscriber -> decode_rgb/decode_depth.
Prints messages/s (a burst with blocking congestion control, so nothing is dropped) and median one-way
latency (paced at 30 Hz), and our overhead as ratios to raw.

    python benchmarks/bench_core.py [--frames 300]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time

import numpy as np
import zenoh

from harvest.v1 import camera_pb2
from harvest_core.frames import decode_depth, decode_rgb, encode_rgbd, intrinsics_msg
from harvest_core.keys import Delivery
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from harvest_core.session import ZenohSettings, open_session

W, H = 640, 480


def receiver(endpoint: str, n_burst: int, n_paced: int) -> None:
    session = open_session(ZenohSettings(connect=[endpoint]))
    out: dict[str, dict] = {}
    # raw
    raw_times: list[tuple[int, int]] = []
    sub = session.declare_subscriber(
        "bench/raw", lambda s: raw_times.append((time.time_ns(), int.from_bytes(s.payload.to_bytes()[:8], "little")))
    )
    ours = TypedSubscriber(session, "bench/ours", camera_pb2.RgbdFrame, Delivery.RELIABLE, capacity=4096)
    print("ready", flush=True)
    total = n_burst + n_paced
    lat_ours, t_ours = [], []
    deadline = time.monotonic() + 300
    while (len(raw_times) < total or len(t_ours) < total) and time.monotonic() < deadline:
        item = ours.recv(timeout=0.5)
        if item is None:
            continue
        f = item.message
        decode_rgb(f)
        decode_depth(f)
        now = time.time_ns()
        t_ours.append(now)
        lat_ours.append(now - f.header.stamp_ns)
    for name, arrivals, lats in (
        ("raw", [a for a, _ in raw_times], [a - s for a, s in raw_times]),
        ("ours", t_ours, lat_ours),
    ):
        burst = arrivals[:n_burst]
        out[name] = {
            "received": len(arrivals),
            "msgs_per_s": (len(burst) - 1) / ((burst[-1] - burst[0]) / 1e9) if len(burst) > 1 else 0.0,
            "median_latency_ms": statistics.median(lats[n_burst:]) / 1e6 if len(lats) > n_burst else float("nan"),
        }
    print(json.dumps(out), flush=True)
    sub.undeclare()
    session.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300, help="frames in the throughput burst")
    ap.add_argument("--paced", type=int, default=60, help="frames sent at 30 Hz for latency")
    ap.add_argument("--role", default="main", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.role == "recv":
        receiver(args.endpoint, args.frames, args.paced)
        return 0

    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
    session = open_session(ZenohSettings(connect=[endpoint]))
    proc = subprocess.Popen(
        [
            sys.executable,
            __file__,
            "--role",
            "recv",
            "--endpoint",
            endpoint,
            "--frames",
            str(args.frames),
            "--paced",
            str(args.paced),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)  # let the subscriptions propagate through the router

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(300, 3000, (H, W), dtype=np.uint16)
    intr = intrinsics_msg(W, H, 616.0, 616.0, 320.0, 240.0)
    raw_payload = bytearray(rgb.tobytes() + depth.tobytes())
    raw_pub = session.declare_publisher("bench/raw", congestion_control=zenoh.CongestionControl.BLOCK)
    our_pub = TypedPublisher(session, "bench/ours", camera_pb2.RgbdFrame, Delivery.RELIABLE)

    def send_raw() -> None:
        raw_payload[:8] = time.time_ns().to_bytes(8, "little")
        raw_pub.put(bytes(raw_payload))

    def send_ours(seq: int) -> None:
        our_pub.put(encode_rgbd(rgb, depth, intr, time.time_ns(), seq, "bench"))

    for _ in range(args.frames):
        send_raw()
    for i in range(args.frames):
        send_ours(i)
    for i in range(args.paced):
        send_raw()
        send_ours(args.frames + i)
        time.sleep(1 / 30)
    result = json.loads(proc.stdout.readline())
    proc.wait(timeout=30)
    raw, ours = result["raw"], result["ours"]
    size_mb = len(raw_payload) / 1e6
    print(f"RGB-D frame {W}x{H}: {size_mb:.2f} MB, burst of {args.frames}, latency over {args.paced} paced frames")
    print(f"{'path':<6} {'received':>9} {'msgs/s':>9} {'MB/s':>8} {'median latency ms':>18}")
    for name, r in (("raw", raw), ("ours", ours)):
        print(
            f"{name:<6} {r['received']:>9} {r['msgs_per_s']:>9.1f} {r['msgs_per_s'] * size_mb:>8.0f} {r['median_latency_ms']:>18.2f}"
        )
    print(
        f"ratio ours/raw: throughput {ours['msgs_per_s'] / raw['msgs_per_s']:.2f}x, "
        f"median latency {ours['median_latency_ms'] / raw['median_latency_ms']:.2f}x"
    )
    session.close()
    router.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
