"""The RealSense source through pyrealsense2's software device: alignment, intrinsics, units, stamps, newest-wins."""

from __future__ import annotations

import time

import numpy as np
import pytest

from harvest.v1 import camera_pb2
from harvest_camera.config import CameraConfig, RealSenseConfig
from harvest_camera.errors import CameraError, DeviceNotFound, FrameTimeout

rs = pytest.importorskip("pyrealsense2")

from harvest_camera.realsense import RealSenseSource  # noqa: E402
from tests.helpers import wait_until  # noqa: E402

from .virtual_realsense import COEFFS, CX, CY, DEPTH_MM, FX, FY, H, VirtualRealSense, W  # noqa: E402


def _cfg(**kw) -> CameraConfig:
    rs_kw = {k: kw.pop(k) for k in list(kw) if k in ("serial", "preset", "depth_units_m", "queue_size")}
    return CameraConfig(width=W, height=H, fps=30, realsense=RealSenseConfig(**rs_kw), **kw)


@pytest.fixture
def vcam():
    cam = VirtualRealSense()
    yield cam
    cam.close()


def test_reads_aligned_frames_with_device_intrinsics_and_capture_stamps(vcam) -> None:
    src = RealSenseSource(_cfg(serial=vcam.serial), devices=vcam.devices)
    with src:
        cap = src.read(2.0)
        assert cap.rgb.shape == (H, W, 3) and cap.rgb.dtype == np.uint8
        assert cap.depth_mm.shape == (H, W) and cap.depth_mm.dtype == np.uint16
        assert np.all(cap.depth_mm[:2] == 0)  # no data stays 0 (the band's edge moves a pixel in alignment)
        assert np.median(cap.depth_mm[10:, 5:-5]) == DEPTH_MM  # aligned to colour, in mm
        assert np.array_equal(cap.rgb[0, :, 1], np.arange(W))
        i = cap.intrinsics
        assert (i.width, i.height, i.fx, i.fy, i.cx, i.cy) == (W, H, FX, FY, CX, CY)
        assert i.distortion_model == "brown_conrady" and np.allclose(i.distortion, COEFFS)
        msg = i.to_msg()
        assert msg.distortion_model == camera_pb2.DISTORTION_BROWN_CONRADY and len(msg.distortion) == 5
        # stamped at capture (the device's global time), not at arrival
        lag_ms = (time.time_ns() - cap.stamp_ns) / 1e6
        assert cap.info["stamp_source"] == "global_time"
        assert vcam.stamp_lag_ms - 5 <= lag_ms <= vcam.stamp_lag_ms + 200
        later = src.read(2.0)
        assert later.stamp_ns > cap.stamp_ns and later.device_frame > cap.device_frame
    assert "serial 822512060001" in src.settings["device"]
    assert src.settings["preset"] == "default: unsupported"  # a software device has no visual preset


def test_depth_in_other_units_is_converted_to_mm() -> None:
    cam = VirtualRealSense(depth_units=0.0001)  # 0.1 mm steps, as with the High Accuracy preset at 1/10 mm
    try:
        with RealSenseSource(_cfg(depth_units_m=0.0001), devices=cam.devices) as src:
            cap = src.read(2.0)
        assert np.median(cap.depth_mm[10:, 5:-5]) == DEPTH_MM
    finally:
        cam.close()


def test_newest_wins_when_the_reader_is_slow(vcam) -> None:
    with RealSenseSource(_cfg(queue_size=4), devices=vcam.devices) as src:
        src.read(2.0)
        first = vcam.injected
        wait_until(lambda: vcam.injected >= first + 9, 10.0, "9 framesets queued behind the slow reader")
        injected = vcam.injected
        cap = src.read(2.0)
        assert cap.device_frame >= injected - 3  # one of the newest, not the oldest still queued (~9 back)
        assert src.discarded >= 1


def test_wrong_serial_names_the_connected_ones(vcam) -> None:
    src = RealSenseSource(_cfg(serial="000000000000"), devices=vcam.devices)
    with pytest.raises(DeviceNotFound, match="822512060001"):
        src.open()
    src.close()


def test_unsupported_mode_is_an_error(vcam) -> None:
    src = RealSenseSource(CameraConfig(width=1280, height=720, fps=30), devices=vcam.devices)
    with pytest.raises(CameraError, match="1280x720@30"):
        src.open()


def test_unplugged_device_times_out_then_is_not_found(vcam) -> None:
    src = RealSenseSource(_cfg(), devices=vcam.devices)
    src.open()
    src.read(2.0)
    vcam.unplug()
    with pytest.raises(FrameTimeout):
        for _ in range(5):  # frames already queued may still come out
            src.read(0.2)
    src.close()
    with pytest.raises(DeviceNotFound, match="none"):
        src.open()
    vcam.replug()
    src.open()
    assert src.read(2.0).depth_mm.shape == (H, W)
    src.close()
