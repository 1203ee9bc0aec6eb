"""Loopback fixtures for the recorder tests: a Zenoh router on a free port, recorder/replay subprocesses."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.session import ZenohSettings, open_session
from harvest_record.constants import READY_LINE
from tests.helpers import WAIT_S, free_port, wait_until

HARVEST = str(Path(sys.executable).with_name("harvest"))


@dataclass
class Router:
    endpoint: str
    session: zenoh.Session


@pytest.fixture
def router() -> Iterator[Router]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
    try:
        yield Router(endpoint, session)
    finally:
        session.close()


@dataclass
class Proc:
    popen: subprocess.Popen
    stderr_path: Path
    stdout_path: Path

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def wait(self, timeout: float = WAIT_S) -> int:
        return self.popen.wait(timeout)

    def terminate(self, timeout: float = WAIT_S) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        return self.popen.wait(timeout)

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(WAIT_S)


def spawn(args: list[str], tmp: Path, name: str) -> Proc:
    out, err = tmp / f"{name}.stdout", tmp / f"{name}.stderr"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(out, "wb") as fo, open(err, "wb") as fe:
        p = subprocess.Popen([HARVEST, *args], stdout=fo, stderr=fe, env=env)
    return Proc(p, err, out)


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in started:
        p.kill()


def start_recorder(procs: list[Proc], router: Router, tmp: Path, out: Path, *args: str) -> Proc:
    p = spawn(["record", "-o", str(out), "-e", router.endpoint, *args], tmp, f"record-{len(procs)}")
    procs.append(p)

    def ready() -> bool:
        if p.popen.poll() is not None:
            raise AssertionError(f"recorder exited {p.popen.returncode}:\n{p.stderr()}")
        return READY_LINE in p.stderr()

    wait_until(ready, what="the recorder's ready line")
    return p


def make_frame(seq: int, stamp_ns: int, w: int = 64, h: int = 48, codec: str = "rgb8", robot: str = "panda0"):
    rng = np.random.default_rng(seq)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = rng.integers(300, 1200, (h, w), dtype=np.uint16)
    return encode_rgbd(
        rgb, depth, intrinsics_msg(w, h, 60.0, 60.0, w / 2, h / 2), stamp_ns, seq, robot, rgb_codec=codec
    )


def make_masks(seq: int, stamp_ns: int, w: int = 64, h: int = 48, n: int = 2, robot: str = "panda0"):
    """InstanceMasks with ``n`` disc-shaped amodal masks that move with ``seq``."""
    from harvest.v1 import perception_pb2
    from harvest_core.masks import encode_mask

    msg = perception_pb2.InstanceMasks(camera_id="wrist", image_width=w, image_height=h, model_id="test")
    msg.header.stamp_ns, msg.header.seq, msg.header.robot_id = stamp_ns, seq, robot
    msg.header.frame_id = "wrist_optical"
    yy, xx = np.mgrid[:h, :w]
    for k in range(n):
        cx, cy, r = (10 + 17 * k + seq) % (w - 10) + 5, h // 2, 6 + k
        mask = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
        inst = msg.instances.add(instance_id=k, score=0.9 - 0.1 * k, class_name="fruit")
        inst.box.x_min, inst.box.y_min, inst.box.x_max, inst.box.y_max = cx - r, cy - r, cx + r, cy + r
        inst.amodal_mask.CopyFrom(encode_mask(mask))
    return msg


def make_targets(seq: int, stamp_ns: int, n: int = 3, robot: str = "panda0"):
    """PickingTargets whose base-frame points are a fixed rigid transform of the camera-frame points."""
    from harvest.v1 import targets_pb2

    msg = targets_pb2.PickingTargets(ttl_ns=2_000_000_000, output_seq=seq)
    msg.header.stamp_ns, msg.header.seq, msg.header.robot_id, msg.header.frame_id = stamp_ns, seq, robot, "panda_link0"
    r = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([0.4, 0.1, 0.5])
    for k in range(n):
        p_cam = np.array([0.05 * k - 0.05, 0.02 * (k % 2), 0.5 + 0.03 * k])
        p_base = r @ p_cam + t
        tg = msg.targets.add(instance_id=k, depth_m=float(p_cam[2]), quality=0.8, score=0.9)
        tg.picking_pixel.u, tg.picking_pixel.v = 20.0 + 5 * k, 24.0
        tg.point_camera_m.x, tg.point_camera_m.y, tg.point_camera_m.z = (float(v) for v in p_cam)
        tg.point_base_m.x, tg.point_base_m.y, tg.point_base_m.z = (float(v) for v in p_base)
    return msg


class Collector:
    """Subscribes to a key on ``session`` and keeps (key, payload, monotonic receive time)."""

    def __init__(self, session: zenoh.Session, key: str) -> None:
        import threading

        self.items: list[tuple[str, bytes, float]] = []
        self.encodings: set[str] = set()
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        t = time.monotonic()
        with self._lock:
            self.items.append((str(sample.key_expr), sample.payload.to_bytes(), t))
            self.encodings.add(str(sample.encoding))

    def __len__(self) -> int:
        with self._lock:
            return len(self.items)

    def close(self) -> None:
        self._sub.undeclare()


def health_of(session: zenoh.Session, robot: str, service: str, timeout: float = 2.0):
    from harvest.v1 import health_pb2
    from harvest_core.keys import health_key

    for reply in session.get(health_key(robot, service), timeout=timeout):
        if reply.ok is not None:
            return health_pb2.Health.FromString(reply.ok.payload.to_bytes())
    return None


def processed(session: zenoh.Session, key: str, service: str = "record") -> int:
    h = health_of(session, "panda0", service)
    if h is None:
        return -1
    return next((s.processed for s in h.streams if s.key == key), 0)
