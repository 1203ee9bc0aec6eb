"""`harvest run camera` in-process over a real Zenoh router: a software-device D415 unplugged and replugged,
and the folder backend; every published frame decodes to what the source produced."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import pytest

from harvest.v1 import camera_pb2, health_pb2
from harvest_camera.config import CameraConfig, FolderConfig
from harvest_camera.folder import write_folder
from harvest_camera.service import SPEC, run_with_source
from harvest_camera.source import Intrinsics
from harvest_core.frames import decode_depth, decode_rgb
from harvest_core.keys import health_key, stream
from harvest_core.service import run_service
from harvest_core.session import ZenohSettings

pytestmark = pytest.mark.slow
ROBOT = "testbot"


def health(session, timeout: float = 1.0) -> health_pb2.Health | None:
    return health_of(session, "camera", timeout)


def health_of(session, service: str, timeout: float = 1.0) -> health_pb2.Health | None:
    for reply in session.get(health_key(ROBOT, service), timeout=timeout):
        if reply.ok is not None:
            return health_pb2.Health.FromString(reply.ok.payload.to_bytes())
    return None


def wait_until(predicate, timeout: float = 15.0, step: float = 0.05):
    deadline = time.monotonic() + timeout
    event = threading.Event()
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        event.wait(step)
    raise AssertionError("condition not met within timeout")


class Frames:
    """Decoded frames of the rgbd stream as a subscriber on another session sees them."""

    def __init__(self, session, camera: str = "wrist") -> None:
        self.items: list[camera_pb2.RgbdFrame] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(stream("rgbd").key(ROBOT, camera), self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.items.append(camera_pb2.RgbdFrame.FromString(sample.payload.to_bytes()))

    def count(self) -> int:
        with self._lock:
            return len(self.items)

    def last(self) -> camera_pb2.RgbdFrame:
        with self._lock:
            return self.items[-1]


def _serve(spec, cfg):
    stop = threading.Event()
    thread = threading.Thread(target=run_service, args=(spec, cfg, stop), daemon=True)
    thread.start()
    return stop, thread


def test_realsense_service_degrades_on_unplug_and_recovers_by_itself(router_endpoint, client_session) -> None:
    pytest.importorskip("pyrealsense2")
    from harvest_camera.realsense import RealSenseSource

    from .virtual_realsense import DEPTH_MM, FX, H, VirtualRealSense, W

    vcam = VirtualRealSense()
    cfg = CameraConfig(
        robot_id=ROBOT,
        width=W,
        height=H,
        fps=30,
        frame_timeout_s=0.3,
        reconnect_period_s=0.1,
        zenoh=ZenohSettings(connect=[router_endpoint]),
    )
    spec = dataclasses.replace(
        SPEC, run=lambda node, c: run_with_source(node, c, RealSenseSource(c, devices=vcam.devices))
    )
    frames = Frames(client_session)
    stop, thread = _serve(spec, cfg)
    try:
        wait_until(lambda: frames.count() >= 5)
        f = frames.last()
        assert f.header.robot_id == ROBOT and f.camera_id == "wrist" and f.header.frame_id == "wrist_optical"
        assert f.intrinsics.fx == FX and f.intrinsics.distortion_model == camera_pb2.DISTORTION_BROWN_CONRADY
        assert decode_rgb(f).shape == (H, W, 3)
        assert np.median(decode_depth(f)[10:, 5:-5]) == DEPTH_MM
        assert abs(time.time_ns() - f.header.stamp_ns) < 1e9  # UTC robot clock
        seqs = [x.header.seq for x in frames.items[:5]]
        assert seqs == sorted(seqs)
        h = wait_until(lambda: (h := health(client_session)) is not None and h.state == health_pb2.HEALTH_OK and h)
        assert "822512060001" in h.info["device"]

        vcam.unplug()
        h = wait_until(
            lambda: (h := health(client_session)) is not None and h.state == health_pb2.HEALTH_DEGRADED and h
        )
        assert "no frames" in h.detail or "cannot open" in h.detail
        wait_until(lambda: "cannot open" in ((h := health(client_session)) and h.detail or ""))
        assert "no RealSense" in health(client_session).detail
        n_lost = frames.count()

        vcam.replug()
        h = wait_until(lambda: (h := health(client_session)) is not None and h.state == health_pb2.HEALTH_OK and h)
        wait_until(lambda: frames.count() >= n_lost + 5)
        assert int(health(client_session).info["reconnects"]) == 1
        assert frames.last().header.seq > frames.items[n_lost - 1].header.seq  # seq continues across a reconnect
    finally:
        stop.set()
        thread.join(timeout=10)
        vcam.close()
    assert not thread.is_alive()


def test_folder_service_publishes_the_folder_and_stops_after_it(tmp_path, router_endpoint, client_session) -> None:
    rng = np.random.default_rng(0)
    pairs = [
        (rng.integers(0, 255, (24, 32, 3), dtype=np.uint8), rng.integers(0, 4000, (24, 32), dtype=np.uint16))
        for _ in range(3)
    ]
    intr = Intrinsics(32, 24, 30.0, 30.0, 15.5, 11.5, (0.1, 0.0, 0.0, 0.0, 0.0), "plumb_bob")
    write_folder(tmp_path / "seq", pairs, intr)
    cfg = CameraConfig(
        robot_id=ROBOT,
        backend="folder",
        width=32,
        height=24,
        fps=20,
        rgb_codec="png",
        folder=FolderConfig(path=str(tmp_path / "seq"), loop=False),
        zenoh=ZenohSettings(connect=[router_endpoint]),
    )
    frames = Frames(client_session)
    stop, thread = _serve(SPEC, cfg)
    try:
        wait_until(lambda: frames.count() >= 3)
        thread.join(timeout=10)
        assert not thread.is_alive(), "a non-looping folder ends the service"
    finally:
        stop.set()
        thread.join(timeout=10)
    for (rgb, depth), f in zip(pairs, frames.items, strict=True):
        assert np.array_equal(decode_rgb(f), rgb) and np.array_equal(decode_depth(f), depth)
        assert f.intrinsics.distortion_model == camera_pb2.DISTORTION_PLUMB_BOB
    stamps = [f.header.stamp_ns for f in frames.items]
    assert all(0.03e9 < b - a < 0.2e9 for a, b in zip(stamps, stamps[1:], strict=False))  # replayed at ~20 fps


def test_the_localiser_takes_the_camera_stream_as_it_takes_the_simulator_s(
    tmp_path, router_endpoint, client_session
) -> None:
    """Same key, message and delivery: the localiser caches the camera's frames (no bad_frame)."""
    from harvest_localiser.config import LocaliserConfig
    from harvest_localiser.service import SPEC as LOCALISER

    rng = np.random.default_rng(1)
    pairs = [(rng.integers(0, 255, (48, 64, 3), dtype=np.uint8), np.full((48, 64), 700, np.uint16))] * 2
    write_folder(tmp_path / "seq", pairs, Intrinsics(64, 48, 60.0, 60.0, 31.5, 23.5))
    zs = ZenohSettings(connect=[router_endpoint])
    cam_cfg = CameraConfig(
        robot_id=ROBOT, backend="folder", fps=20, folder=FolderConfig(str(tmp_path / "seq")), zenoh=zs
    )
    loc_cfg = LocaliserConfig(robot_id=ROBOT, zenoh=zs)
    stops = []
    try:
        stops.append(_serve(LOCALISER, loc_cfg))
        key = stream("rgbd").key(ROBOT, loc_cfg.camera_id)

        def cached() -> int:
            for reply in client_session.get(health_key(ROBOT, "localiser"), timeout=1.0):
                if reply.ok is not None:
                    h = health_pb2.Health.FromString(reply.ok.payload.to_bytes())
                    st = [s for s in h.streams if s.key == key]
                    if st and st[0].drop_reasons.get("bad_frame", 0):
                        raise AssertionError(f"localiser rejected camera frames: {st[0]}")
                    return st[0].processed if st else 0
            return 0

        wait_until(
            lambda: (h := health_of(client_session, "localiser")) is not None and h.state == health_pb2.HEALTH_OK
        )
        stops.append(_serve(SPEC, cam_cfg))
        wait_until(lambda: cached() >= 5, timeout=30.0)
    finally:
        for stop, _ in stops:
            stop.set()
        for _, thread in stops:
            thread.join(timeout=10)
