"""Throughput the recorder sustains, as ratios to same-run baselines.

    python benchmarks/bench_record.py [--frames 120] [--small 5000] [--json]

1. Writer (in process): 640x480 RGB-D frames (rgb8 + uint16 depth, ~1.5 MB) and small mask messages through
   ``RecordingWriter`` with zstd / lz4 / no compression. Baseline: writing the same bytes to a plain file.
2. End to end: a ``harvest record`` subprocess connected to a router in this process; this process publishes
   as fast as Zenoh takes it (reliable stream, BLOCK) and times until the recorder reports every message written
   (its health counters). Baseline: the same publication into a subscriber in a second client process that only
   counts bytes (Zenoh transport alone). Reported: MB/s, messages/s, drops.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from harvest.v1 import camera_pb2, perception_pb2  # noqa: E402
from harvest_core.frames import encode_rgbd, intrinsics_msg  # noqa: E402
from harvest_core.keys import STREAMS  # noqa: E402
from harvest_core.pubsub import TypedPublisher  # noqa: E402
from harvest_core.session import ZenohSettings, open_session  # noqa: E402
from harvest_record.constants import READY_LINE  # noqa: E402
from harvest_record.writer import RecordingWriter, WriterOptions  # noqa: E402

LOG = logging.getLogger("bench_record")
MB = 1 << 20
HARVEST = str(Path(sys.executable).with_name("harvest"))
KEY = "harvest/bench/arm/joint_trajectory"  # a reliable (BLOCK) stream: the publisher never drops
TIMEOUT_S = 300.0


def frames(n: int) -> list[bytes]:
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:480, :640]
    out = []
    for i in range(n):
        # camera-like content (smooth gradients + noise), not incompressible random bytes
        rgb = np.stack([(xx + i) % 256, (yy * 2) % 256, (xx + yy) % 256], -1).astype(np.uint8)
        rgb = np.clip(rgb + rng.normal(0, 6, rgb.shape), 0, 255).astype(np.uint8)
        depth = (600 + 200 * np.sin(xx / 50 + i / 10) + rng.normal(0, 3, xx.shape)).astype(np.uint16)
        f = encode_rgbd(rgb, depth, intrinsics_msg(640, 480, 600, 600, 320, 240), 1 + i, i, "bench")
        out.append(f.SerializeToString())
    return out


def small(n: int) -> list[bytes]:
    from harvest_core.masks import encode_mask

    msg = perception_pb2.InstanceMasks(image_width=640, image_height=480, model_id="bench")
    m = np.zeros((40, 40), bool)
    m[5:35, 5:35] = True
    for k in range(4):
        msg.instances.add(instance_id=k, score=0.9).amodal_mask.CopyFrom(encode_mask(m))
    base = msg.SerializeToString()
    return [base] * n


def bench_writer(payloads: list[bytes], mtype, tmp: Path) -> dict:
    total = sum(len(p) for p in payloads)
    res = {}
    t = time.perf_counter()
    with open(tmp / "raw.bin", "wb") as f:
        for p in payloads:
            f.write(p)
    raw = time.perf_counter() - t
    res["raw_file"] = {"MB_s": total / MB / raw, "msg_s": len(payloads) / raw, "ratio_to_raw": 1.0}
    for comp in ("zstd", "lz4", "none"):
        path = tmp / f"w-{comp}.mcap"
        t = time.perf_counter()
        with RecordingWriter(path, WriterOptions(compression=comp)) as w:
            for i, p in enumerate(payloads):
                w.write("harvest/bench/x", p, i + 1, i + 1, mtype)
        dt = time.perf_counter() - t
        res[comp] = {
            "MB_s": total / MB / dt,
            "msg_s": len(payloads) / dt,
            "ratio_to_raw": raw / dt,
            "file_ratio": path.stat().st_size / total,
        }
        path.unlink()
    return res


def _wait(pred, what: str) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while time.monotonic() < deadline:
        if pred():
            return
        time.sleep(0.01)
    raise TimeoutError(what)


def _processed(session, key: str) -> int:
    from harvest.v1 import health_pb2

    for reply in session.get("harvest/bench/record/health", timeout=2.0):
        if reply.ok is not None:
            h = health_pb2.Health.FromString(reply.ok.payload.to_bytes())
            return next((s.processed + sum(s.drop_reasons.values()) for s in h.streams if s.key == key), 0)
    return 0


_COUNTER = """
import sys, time, zenoh, json
conf = zenoh.Config(); conf.insert_json5("mode", '"client"'); conf.insert_json5("connect/endpoints", json.dumps([sys.argv[1]]))
conf.insert_json5("scouting/multicast/enabled", "false")
n = [0, 0]
def cb(s):
    n[0] += 1; n[1] += len(s.payload.to_bytes())
with zenoh.open(conf) as z:
    sub = z.declare_subscriber(sys.argv[2], cb)
    print("ready", flush=True)
    want = int(sys.argv[3])
    while n[0] < want:
        time.sleep(0.001)
    print(json.dumps(n), flush=True)
"""


def bench_end_to_end(payloads: list[bytes], tmp: Path, foxglove: bool) -> dict:
    from harvest_core.keys import Delivery

    total = sum(len(p) for p in payloads)
    port = 17000 + os.getpid() % 20000
    ep = f"tcp/127.0.0.1:{port}"
    router = open_session(ZenohSettings(mode="router", connect=[], listen=[ep]))
    out = {}
    try:
        pub = TypedPublisher(router, KEY, STREAMS["joint_trajectory"].message, Delivery.RELIABLE)
        # baseline: Zenoh transport into a counting subscriber process
        counter = subprocess.Popen([sys.executable, "-c", _COUNTER, ep, KEY, str(len(payloads))],
                                   stdout=subprocess.PIPE, text=True)  # fmt: skip
        assert counter.stdout.readline().strip() == "ready"
        probe = router.declare_publisher(KEY)
        _wait(lambda: probe.matching_status.matching, "counter subscribed")
        t = time.perf_counter()
        for p in payloads:
            pub.put_bytes(p)
        counter.stdout.readline()
        base = time.perf_counter() - t
        counter.wait(30)
        _wait(lambda: not probe.matching_status.matching, "counter gone")
        out["zenoh_only"] = {"MB_s": total / MB / base, "msg_s": len(payloads) / base, "ratio": 1.0}
        # the recorder
        mcap = tmp / f"e2e-{foxglove}.mcap"
        err = open(tmp / "rec.stderr", "w+")  # noqa: SIM115
        args = [HARVEST, "record", KEY, "-o", str(mcap), "-f", "--robot", "bench", "-e", ep, "--json"]
        if not foxglove:
            args.append("--no-foxglove")
        rec = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=err, text=True)
        _wait(lambda: READY_LINE in Path(tmp / "rec.stderr").read_text(), "recorder ready")
        _wait(lambda: probe.matching_status.matching, "recorder subscribed")
        t = time.perf_counter()
        for p in payloads:
            pub.put_bytes(p)
        _wait(lambda: _processed(router, KEY) >= len(payloads), "recorder wrote everything")
        dt = time.perf_counter() - t
        rec.terminate()
        summary = json.loads(rec.communicate(timeout=120)[0].strip().splitlines()[-1])
        err.close()
        topic = summary["topics"][KEY]
        out["recorder"] = {
            "MB_s": total / MB / dt,
            "msg_s": len(payloads) / dt,
            "ratio": base / dt,
            "written": topic["written"],
            "dropped": sum(topic["dropped"].values()),
        }
        probe.undeclare()
        pub.close()
    finally:
        router.close()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=120, help="640x480 RGB-D frames (~1.5 MB each)")
    ap.add_argument("--small", type=int, default=5000, help="small messages")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    big, little = frames(args.frames), small(args.small)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        res = {
            "writer_frames_1.5MB": bench_writer(big, camera_pb2.RgbdFrame, tmp),
            "writer_small": bench_writer(little, perception_pb2.InstanceMasks, tmp),
            "e2e_frames_1.5MB": bench_end_to_end(big, tmp, foxglove=False),
            "e2e_small": bench_end_to_end(little, tmp, foxglove=False),
        }
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    from harvest_core.cpu import bench_header

    print(bench_header())  # the CPU (model, AMX / AVX-512 BF16 / VNNI) beside every figure below
    for name, rows in res.items():
        print(name)
        for k, v in rows.items():
            extra = "  ".join(f"{a}={b:.3g}" if isinstance(b, float) else f"{a}={b}" for a, b in v.items())
            print(f"  {k:<12} {extra}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
