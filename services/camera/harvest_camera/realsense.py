"""The RealSense backend: colour + depth from one device, depth aligned to colour, stamped on the robot clock.

Works at sensor level (``rs.sensor.open/start`` into an ``rs.syncer``, then ``rs.align`` to colour) rather than
through ``rs.pipeline``, so that the same code drives a real D415 and a ``rs.software_device`` whose frames a
test injects. pyrealsense2 is imported when a source opens, never at import time (the folder backend and the
service's other dependencies do not need it).

Stamps: with ``global_time_enabled`` (D400 default) librealsense maps the device's hardware clock to host
time, so ``frame.get_timestamp()`` is the exposure time in host milliseconds since the epoch: that is the
stamp (the robot clock on hardware is UTC, chrony/PTP-synchronised; docs/conventions.md). In any other domain,
or when that time is implausible (more than ``MAX_STAMP_SKEW_S`` from now), the host time at arrival is used
and ``stamp_source`` says so.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from harvest_core.camera import PinholeCamera

from .config import CameraConfig
from .errors import CameraError, DeviceNotFound, FrameTimeout
from .source import Capture, FrameSource

log = logging.getLogger(__name__)

MAX_STAMP_SKEW_S = 2.0


def _rs():
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        raise CameraError(
            f"the realsense backend needs pyrealsense2 (pip install harvest-camera[realsense]); import failed: {exc}"
        ) from exc
    return rs


def _default_devices() -> list[Any]:
    rs = _rs()
    return list(rs.context().query_devices())


def _info(dev, key) -> str:
    try:
        return dev.get_info(key) if dev.supports(key) else ""
    except RuntimeError:
        return ""


def _set_option(sensor, option, value: float, what: str) -> str:
    """Set ``option`` when the sensor has it and allows writing; returns what happened (for health info)."""
    try:
        if not sensor.supports(option):
            return f"{what}: unsupported"
        if sensor.is_option_read_only(option):
            return f"{what}: read-only ({sensor.get_option(option):g})"
        sensor.set_option(option, value)
        return f"{what}: {value:g}"
    except RuntimeError as exc:
        return f"{what}: failed ({exc})"


def _intrinsics(profile) -> PinholeCamera:
    rs = _rs()
    i = profile.as_video_stream_profile().get_intrinsics()
    model = {
        rs.distortion.none: "none",
        rs.distortion.brown_conrady: "brown_conrady",
        rs.distortion.inverse_brown_conrady: "inverse_brown_conrady",
        rs.distortion.modified_brown_conrady: "brown_conrady",
    }.get(i.model, "none")
    coeffs = tuple(float(c) for c in i.coeffs[:5])
    if model != "none" and not any(coeffs):
        model = "none"  # D415 colour reports Brown-Conrady with all-zero coefficients
    fx, fy, cx, cy = float(i.fx), float(i.fy), float(i.ppx), float(i.ppy)
    return PinholeCamera(i.width, i.height, fx, fy, cx, cy, distortion=coeffs, distortion_model=model)


class RealSenseSource(FrameSource):
    """One RealSense device chosen by serial. ``devices`` lists candidate ``rs.device`` objects (default: an
    ``rs.context()`` enumeration on every open, so a replugged camera is found again)."""

    def __init__(
        self,
        cfg: CameraConfig,
        devices: Callable[[], Sequence[Any]] | None = None,
        clock_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        self.cfg = cfg
        self._devices = devices or _default_devices
        self._clock_ns = clock_ns
        self._sensors: list[Any] = []
        self._sync: Any = None
        self._align: Any = None
        self._device: Any = None
        self.intrinsics: PinholeCamera | None = None
        self.serial = ""
        self.settings: dict[str, str] = {}
        self.discarded = 0  # complete framesets skipped because a newer one was queued

    @property
    def description(self) -> str:
        return f"realsense {self.serial or self.cfg.realsense.serial or '(first found)'}"

    # ---- open ----------------------------------------------------------------------------------------
    def _find(self):
        rs = _rs()
        want = self.cfg.realsense.serial
        try:
            devices = list(self._devices())
        except RuntimeError as exc:
            raise DeviceNotFound(f"device enumeration failed: {exc}") from exc
        serials = [_info(d, rs.camera_info.serial_number) for d in devices]
        for dev, serial in zip(devices, serials, strict=True):
            if not want or serial == want:
                return dev, serial
        found = ", ".join(s or "?" for s in serials) or "none"
        raise DeviceNotFound(f"no RealSense with serial {want or '(any)'} (connected: {found})")

    def _profile(self, sensor, stream, fmt):
        c = self.cfg
        for p in sensor.get_stream_profiles():
            if p.stream_type() != stream or p.format() != fmt or p.fps() != c.fps:
                continue
            v = p.as_video_stream_profile()
            if (v.width(), v.height()) == (c.width, c.height):
                return p
        raise CameraError(
            f"{sensor.get_info(_rs().camera_info.name)} has no {stream} {fmt} {c.width}x{c.height}@{c.fps}"
        )

    def _apply_settings(self, dev, depth_sensor, colour_sensor) -> None:
        rs = _rs()
        rc = self.cfg.realsense
        s = self.settings
        if rc.preset.endswith(".json"):
            try:
                adv = rs.rs400_advanced_mode(dev)
                if not adv.is_enabled():
                    raise CameraError("advanced mode is off (enable it once in realsense-viewer)")
                adv.load_json(Path(rc.preset).read_text())
                s["preset"] = rc.preset
            except (RuntimeError, OSError, CameraError) as exc:
                raise CameraError(f"preset {rc.preset}: {exc}") from exc
        else:
            value = getattr(rs.rs400_visual_preset, rc.preset)
            s["preset"] = _set_option(depth_sensor, rs.option.visual_preset, float(int(value)), rc.preset)
        s["depth_units"] = _set_option(depth_sensor, rs.option.depth_units, rc.depth_units_m, "depth_units")
        s["emitter"] = _set_option(depth_sensor, rs.option.emitter_enabled, float(rc.emitter), "emitter")
        s["global_time"] = _set_option(depth_sensor, rs.option.global_time_enabled, 1.0, "global_time")
        _set_option(colour_sensor, rs.option.global_time_enabled, 1.0, "global_time")
        s["auto_exposure"] = _set_option(
            colour_sensor, rs.option.enable_auto_exposure, float(rc.auto_exposure), "auto_exposure"
        )

    def open(self) -> None:
        rs = _rs()
        self.close()
        dev, serial = self._find()
        depth_sensor = colour_sensor = None
        for sensor in dev.query_sensors():
            kinds = {p.stream_type() for p in sensor.get_stream_profiles()}
            if rs.stream.depth in kinds and depth_sensor is None:
                depth_sensor = sensor
            elif rs.stream.color in kinds and colour_sensor is None:
                colour_sensor = sensor
        if depth_sensor is None or colour_sensor is None:
            raise CameraError(f"device {serial} lacks a depth or a colour sensor")
        depth_profile = self._profile(depth_sensor, rs.stream.depth, rs.format.z16)
        colour_profile = self._profile(colour_sensor, rs.stream.color, rs.format.rgb8)
        self._apply_settings(dev, depth_sensor, colour_sensor)
        self._sync = rs.syncer(self.cfg.realsense.queue_size)
        try:
            for sensor, profile in ((depth_sensor, depth_profile), (colour_sensor, colour_profile)):
                sensor.open(profile)
                self._sensors.append(sensor)
                sensor.start(self._sync)
        except RuntimeError as exc:
            self.close()
            raise CameraError(f"device {serial}: cannot start streaming: {exc}") from exc
        self._align = rs.align(rs.stream.color)
        self._device = dev
        self.serial = serial
        self.intrinsics = _intrinsics(colour_profile)
        self.settings["device"] = f"{_info(dev, rs.camera_info.name)} serial {serial}"
        self.settings["firmware"] = _info(dev, rs.camera_info.firmware_version)
        log.info(
            "opened %s: %dx%d@%d, %s",
            self.settings["device"],
            self.cfg.width,
            self.cfg.height,
            self.cfg.fps,
            {k: v for k, v in self.settings.items() if k not in ("device",)},
        )

    # ---- read ----------------------------------------------------------------------------------------
    @staticmethod
    def _complete(fs) -> bool:
        return bool(fs) and fs.size() >= 2 and bool(fs.get_depth_frame()) and bool(fs.get_color_frame())

    def _wait(self, timeout_s: float):
        if self._sync is None:
            raise FrameTimeout("source is not open")
        deadline = time.monotonic() + timeout_s
        while True:
            left_ms = int(max(deadline - time.monotonic(), 0.0) * 1000)
            ok, fs = self._sync.try_wait_for_frames(max(left_ms, 1))
            if ok and self._complete(fs):
                break
            if time.monotonic() >= deadline:
                raise FrameTimeout(f"no colour + depth pair from {self.serial} within {timeout_s:g} s")
        while True:  # newest wins: skip complete framesets already queued behind this one
            newer = self._sync.poll_for_frames()
            if not newer:
                return fs
            if self._complete(newer):
                fs = newer
                self.discarded += 1

    def _stamp(self, frame) -> tuple[int, str]:
        rs = _rs()
        now = self._clock_ns()
        domain = frame.get_frame_timestamp_domain()
        if domain in (rs.timestamp_domain.global_time, rs.timestamp_domain.system_time):
            stamp = int(round(frame.get_timestamp() * 1e6))
            if abs(stamp - now) <= MAX_STAMP_SKEW_S * 1e9:
                return stamp, str(domain).rsplit(".", 1)[-1]
        return now, "arrival"

    def read(self, timeout_s: float) -> Capture:
        try:
            return self._read(timeout_s)
        except RuntimeError as exc:  # librealsense reports a lost device as RuntimeError
            raise CameraError(f"device {self.serial}: {exc}") from exc

    def _read(self, timeout_s: float) -> Capture:
        fs = self._wait(timeout_s)
        if self._align is None or self.intrinsics is None:
            raise FrameTimeout("source is not open")
        aligned = self._align.process(fs)
        depth_frame = aligned.get_depth_frame()
        colour_frame = aligned.get_color_frame()
        stamp, source = self._stamp(colour_frame)
        depth = np.asanyarray(depth_frame.get_data())
        units_mm = depth_frame.get_units() * 1000.0
        if abs(units_mm - 1.0) < 1e-6:
            depth_mm = depth.astype(np.uint16, copy=True)
        else:
            depth_mm = np.clip(np.rint(depth.astype(np.float32) * units_mm), 0, 65535).astype(np.uint16)
        rgb = np.array(np.asanyarray(colour_frame.get_data()), dtype=np.uint8, copy=True)
        if rgb.shape != (self.cfg.height, self.cfg.width, 3) or depth_mm.shape != rgb.shape[:2]:
            raise CameraError(f"unexpected frame shapes rgb {rgb.shape} depth {depth_mm.shape}")
        return Capture(
            rgb, depth_mm, self.intrinsics, stamp, int(colour_frame.get_frame_number()), {"stamp_source": source}
        )

    # ---- close ---------------------------------------------------------------------------------------
    def close(self) -> None:
        for op in [s.stop for s in self._sensors] + [s.close for s in self._sensors]:
            try:
                op()
            except RuntimeError:  # already stopped, or the device is gone
                pass
        self._sensors = []
        self._sync = None
        self._align = None
        self._device = None
