"""The folder source and the connection state machine, without Zenoh."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from harvest_camera.config import CameraConfig, FolderConfig, RealSenseConfig
from harvest_camera.errors import CameraError, DeviceNotFound, SourceExhausted
from harvest_camera.folder import FolderSource, write_folder
from harvest_camera.runner import CameraRunner, State
from harvest_camera.source import Intrinsics
from harvest_core.errors import ConfigError

INTR = Intrinsics(16, 12, 20.0, 20.0, 7.5, 5.5)


def _folder(tmp_path, n: int = 2):
    pairs = [(np.full((12, 16, 3), i, np.uint8), np.full((12, 16), 500 + i, np.uint16)) for i in range(n)]
    return write_folder(tmp_path / "f", pairs, INTR)


def _cfg(path, loop=True, **kw) -> CameraConfig:
    return CameraConfig(backend="folder", width=16, height=12, fps=200, folder=FolderConfig(str(path), loop), **kw)


def test_folder_round_trip_and_loop(tmp_path) -> None:
    with FolderSource(_cfg(_folder(tmp_path))) as src:
        got = [src.read(1.0) for _ in range(3)]
    assert [int(c.depth_mm[0, 0]) for c in got] == [500, 501, 500]
    assert got[1].rgb.shape == (12, 16, 3) and got[1].rgb[0, 0, 0] == 1
    assert got[0].intrinsics == INTR
    assert got[0].stamp_ns < got[1].stamp_ns


def test_folder_without_loop_is_exhausted(tmp_path) -> None:
    with FolderSource(_cfg(_folder(tmp_path), loop=False)) as src:
        src.read(1.0), src.read(1.0)
        with pytest.raises(SourceExhausted):
            src.read(1.0)


def test_folder_errors_name_the_problem(tmp_path) -> None:
    with pytest.raises(DeviceNotFound, match="does not exist"):
        FolderSource(_cfg(tmp_path / "nope")).open()
    path = _folder(tmp_path)
    import cv2

    cv2.imwrite(str(path / "depth" / "000000.png"), np.zeros((12, 16), np.uint8))
    with FolderSource(_cfg(path)) as src, pytest.raises(CameraError, match="16-bit"):
        src.read(1.0)


def test_config_names_bad_fields(tmp_path) -> None:
    with pytest.raises(ConfigError, match="folder.path"):
        CameraConfig(backend="folder")
    with pytest.raises(ConfigError, match="backend"):
        CameraConfig(backend="kinect")
    with pytest.raises(ConfigError, match="preset"):
        RealSenseConfig(preset="sharp")


class FlakySource:
    """A source that fails to open ``fail_opens`` times, then reads ``good`` captures, then times out."""

    description = "flaky"

    def __init__(self, fail_opens: int, good: int, capture) -> None:
        self.fail_opens, self.good, self.capture = fail_opens, good, capture
        self.opens = self.closes = 0

    def open(self) -> None:
        self.opens += 1
        if self.fail_opens > 0:
            self.fail_opens -= 1
            raise DeviceNotFound("unplugged")

    def read(self, timeout_s: float):
        from harvest_camera.errors import FrameTimeout

        if self.good <= 0:
            raise FrameTimeout("nothing")
        self.good -= 1
        return self.capture

    def close(self) -> None:
        self.closes += 1


def test_runner_degrades_and_recovers(tmp_path) -> None:
    with FolderSource(_cfg(_folder(tmp_path))) as real:
        capture = real.read(1.0)
    t = [0.0]
    src = FlakySource(fail_opens=2, good=3, capture=capture)
    runner = CameraRunner(src, _cfg(tmp_path, frame_timeout_s=0.5, reconnect_period_s=0.2), clock=lambda: t[0])
    stop = threading.Event()
    assert runner.step(stop) is None and runner.state is State.DEGRADED and "unplugged" in runner.reason
    t[0] += 0.25
    assert runner.step(stop) is None and runner.failures == 2
    t[0] += 0.25
    assert runner.step(stop) is capture and runner.state is State.OK and runner.reason == ""
    runner.step(stop), runner.step(stop)
    assert runner.step(stop) is None and runner.state is State.OK  # a short gap is not a loss
    t[0] += 0.6
    assert runner.step(stop) is None and runner.state is State.DEGRADED and "no frames" in runner.reason
    assert src.closes == 1 and not runner.is_open
    src.good = 1
    t[0] += 0.25
    assert runner.step(stop) is capture and runner.state is State.OK and runner.reconnects == 1
