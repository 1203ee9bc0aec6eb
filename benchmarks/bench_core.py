"""Zenoh spine benchmark: 1.5 MB RGB-D frames between two processes, our typed stream vs raw Zenoh bytes.

Three paths in the same invocation over the same router, each a burst then paced frames:
- raw: ``session.put`` of the same 1.5 MB of pixel bytes, a plain subscriber taking the payload's bytes;
- message: the protobuf way, ``encode_rgbd`` -> ``TypedPublisher.put`` (SerializeToString) ->
  ``TypedSubscriber`` (FromString) -> ``decode_rgb`` / ``decode_depth`` (what the services did before 0.3.0);
- ours: ``rgbd_payload`` (the same RgbdFrame bytes, pixels copied once) -> ``put_bytes`` ->
  ``TypedSubscriber(decoder=RgbdFrameView.parse)`` (pixels stay in the payload) -> the same decoders.
Prints messages/s (a burst with blocking congestion control, so nothing is dropped) and median one-way latency
(paced at 30 Hz), and each typed path as ratios to raw. The goal of issue 19: ours/raw throughput >= 0.7.

    python benchmarks/bench_core.py [--frames 300] [--paced 60]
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
from harvest_core.frames import RgbdFrameView, decode_depth, decode_rgb, encode_rgbd, intrinsics_msg, rgbd_payload
from harvest_core.keys import Delivery
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from harvest_core.session import ZenohSettings, open_session

W, H = 640, 480
PATHS = ("raw", "message", "ours")


def receiver(endpoint: str, n_burst: int, n_paced: int) -> None:
    session = open_session(ZenohSettings(connect=[endpoint]))
    arrivals: dict[str, list[tuple[int, int]]] = {p: [] for p in PATHS}  # (arrival ns, send stamp ns)

    def on_raw(s: zenoh.Sample) -> None:
        data = s.payload.to_bytes()
        arrivals["raw"].append((time.time_ns(), int.from_bytes(data[:8], "little")))

    def on_typed(path: str):
        def handle(item) -> None:
            f = item.message
            decode_rgb(f)
            decode_depth(f)
            arrivals[path].append((time.time_ns(), f.header.stamp_ns))

        return handle

    subs = [
        session.declare_subscriber("bench/raw", on_raw),
        TypedSubscriber(
            session, "bench/message", camera_pb2.RgbdFrame, Delivery.RELIABLE, on_message=on_typed("message")
        ),
        TypedSubscriber(
            session,
            "bench/ours",
            camera_pb2.RgbdFrame,
            Delivery.RELIABLE,
            on_message=on_typed("ours"),
            decoder=RgbdFrameView.parse,
        ),
    ]
    print("ready", flush=True)
    total = n_burst + n_paced
    deadline = time.monotonic() + 300
    while any(len(a) < total for a in arrivals.values()) and time.monotonic() < deadline:
        time.sleep(0.05)
    out: dict[str, dict] = {}
    for name, got in arrivals.items():
        burst = [a for a, _ in got[:n_burst]]
        lats = [a - s for a, s in got[n_burst:]]
        out[name] = {
            "received": len(got),
            "msgs_per_s": (len(burst) - 1) / ((burst[-1] - burst[0]) / 1e9) if len(burst) > 1 else 0.0,
            "median_latency_ms": statistics.median(lats) / 1e6 if lats else float("nan"),
        }
    print(json.dumps(out), flush=True)
    for s in subs:
        s.undeclare() if hasattr(s, "undeclare") else s.close()
    session.close()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=300, help="frames in each path's throughput burst")
    ap.add_argument("--paced", type=int, default=60, help="frames of each path sent at 30 Hz for latency")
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
    cmd = [sys.executable, __file__, "--role", "recv", "--endpoint", endpoint]
    proc = subprocess.Popen(
        [*cmd, "--frames", str(args.frames), "--paced", str(args.paced)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
    time.sleep(0.5)  # let the subscriptions propagate through the router

    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(300, 3000, (H, W), dtype=np.uint16)
    intr = intrinsics_msg(W, H, 616.0, 616.0, 320.0, 240.0)
    raw_payload = bytearray(rgb.tobytes() + depth.tobytes())
    raw_pub = session.declare_publisher("bench/raw", congestion_control=zenoh.CongestionControl.BLOCK)
    msg_pub = TypedPublisher(session, "bench/message", camera_pb2.RgbdFrame, Delivery.RELIABLE)
    our_pub = TypedPublisher(session, "bench/ours", camera_pb2.RgbdFrame, Delivery.RELIABLE)

    def send(path: str, seq: int) -> None:
        if path == "raw":
            raw_payload[:8] = time.time_ns().to_bytes(8, "little")
            raw_pub.put(bytes(raw_payload))  # the raw path also hands Zenoh a fresh buffer per frame
        elif path == "message":
            msg_pub.put(encode_rgbd(rgb, depth, intr, time.time_ns(), seq, "bench"))
        else:
            our_pub.put_bytes(rgbd_payload(rgb, depth, intr, time.time_ns(), seq, "bench"))

    for path in PATHS:
        for i in range(args.frames):
            send(path, i)
    for i in range(args.paced):
        for path in PATHS:
            send(path, args.frames + i)
        time.sleep(1 / 30)
    result = json.loads(proc.stdout.readline())
    proc.wait(timeout=30)
    size_mb = len(raw_payload) / 1e6
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every ratio below
    print(f"RGB-D frame {W}x{H}: {size_mb:.2f} MB, burst of {args.frames}, latency over {args.paced} paced frames")
    print(f"{'path':<8} {'received':>9} {'msgs/s':>9} {'MB/s':>8} {'median latency ms':>18}")
    for name in PATHS:
        r = result[name]
        print(
            f"{name:<8} {r['received']:>9} {r['msgs_per_s']:>9.1f} {r['msgs_per_s'] * size_mb:>8.0f} "
            f"{r['median_latency_ms']:>18.2f}"
        )
    raw = result["raw"]
    for name in ("message", "ours"):
        r = result[name]
        print(
            f"ratio {name}/raw: throughput {r['msgs_per_s'] / raw['msgs_per_s']:.2f}x, "
            f"median latency {r['median_latency_ms'] / raw['median_latency_ms']:.2f}x"
        )
    session.close()
    router.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
