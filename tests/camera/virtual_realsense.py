"""A D415 stand-in built from pyrealsense2's own software-device API: frames are injected into a virtual device.

``VirtualRealSense`` owns an ``rs.software_device`` with a "Stereo Module" (Z16 depth) and an "RGB Camera"
(RGB8) sensor, factory-like intrinsics and Brown-Conrady distortion, a depth-to-colour extrinsic, and a
thread that injects a synthetic scene at ``fps``. ``unplug()`` stops the frames and hides the device from the
enumeration (what a pulled USB cable does); ``replug()`` builds a fresh device with the same serial.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pyrealsense2 as rs

W, H, FPS = 64, 48, 30
FX, FY, CX, CY = 60.0, 61.0, 31.5, 23.5
COEFFS = [0.05, -0.02, 0.001, 0.0005, 0.0]
DEPTH_MM = 800  # a wall 0.8 m away


def _stream(kind, uid, fmt, bpp, fps, w, h):
    v = rs.video_stream()
    v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = kind, 0, uid, w, h, fps, bpp, fmt
    i = rs.intrinsics()
    s = w / W
    i.width, i.height, i.fx, i.fy, i.ppx, i.ppy = w, h, FX * s, FY * s, (CX + 0.5) * s - 0.5, (CY + 0.5) * s - 0.5
    i.model = rs.distortion.brown_conrady
    i.coeffs = COEFFS
    v.intrinsics = i
    return v


class VirtualRealSense:
    def __init__(
        self, serial: str = "822512060001", fps: int = FPS, depth_units: float = 0.001, width: int = W, height: int = H
    ) -> None:
        self.serial = serial
        self.width, self.height = width, height
        self.fps = fps
        self.depth_units = depth_units
        self.plugged = False
        self.injected = 0
        self.stamp_lag_ms = 30.0  # exposure happened this long before the frame is injected
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.replug()

    def _build(self) -> None:
        dev = rs.software_device()
        dev.register_info(rs.camera_info.name, "Intel RealSense D415 (software device)")
        dev.register_info(rs.camera_info.serial_number, self.serial)
        dev.register_info(rs.camera_info.firmware_version, "5.16.0.1")
        self.depth_sensor = dev.add_sensor("Stereo Module")
        self.colour_sensor = dev.add_sensor("RGB Camera")
        self.depth_profile = self.depth_sensor.add_video_stream(
            _stream(rs.stream.depth, 0, rs.format.z16, 2, self.fps, self.width, self.height)
        )
        self.colour_profile = self.colour_sensor.add_video_stream(
            _stream(rs.stream.color, 1, rs.format.rgb8, 3, self.fps, self.width, self.height)
        )
        self.depth_sensor.add_read_only_option(rs.option.depth_units, self.depth_units)
        e = rs.extrinsics()
        e.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
        e.translation = [0.0, 0.0, 0.0]  # co-located: alignment keeps the wall's depth per pixel
        self.depth_profile.register_extrinsics_to(self.colour_profile, e)
        dev.create_matcher(rs.matchers.default)
        self.device = dev

    def devices(self) -> list:
        """The enumeration the source sees (``RealSenseSource(cfg, devices=vcam.devices)``)."""
        return [self.device] if self.plugged else []

    def _inject(self) -> None:
        n = 0
        period = 1.0 / self.fps
        raw = int(round(DEPTH_MM * 0.001 / self.depth_units))
        w, h = self.width, self.height
        depth = np.full((h, w), raw, np.uint16)
        depth[:4, :] = 0  # a band without data
        colour = np.zeros((h, w, 3), np.uint8)
        colour[..., 1] = (np.arange(w) % 256).astype(np.uint8)[None, :]
        next_due = time.monotonic()
        while not self._stop.wait(max(0.0, next_due - time.monotonic())):
            next_due += period
            ts = time.time() * 1000.0 - self.stamp_lag_ms
            colour[..., 0] = n % 256
            for sensor, profile, pixels, bpp in (
                (self.depth_sensor, self.depth_profile, depth, 2),
                (self.colour_sensor, self.colour_profile, colour, 3),
            ):
                f = rs.software_video_frame()
                f.pixels, f.bpp, f.stride = pixels.copy(), bpp, bpp * w
                f.timestamp, f.domain, f.frame_number = ts, rs.timestamp_domain.global_time, n
                f.profile = profile.as_video_stream_profile()
                if bpp == 2:
                    f.depth_units = self.depth_units
                try:
                    sensor.on_video_frame(f)
                except RuntimeError:  # sensor not started (yet / any more): a camera nobody reads
                    pass
            n += 1
            self.injected = n

    def unplug(self) -> None:
        self.plugged = False
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def replug(self) -> None:
        self.unplug()
        self._build()
        self._stop = threading.Event()
        self.plugged = True
        self._thread = threading.Thread(target=self._inject, name="virtual-d415", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self.unplug()
