"""The localiser measures how far frame stamps are from the robot clock (joint states) when frames arrive."""

from __future__ import annotations

import numpy as np

from harvest_localiser.clock import CLOCK_LAG_S, MAX_LATENCY_S, ClockMonitor
from harvest_localiser.config import LocaliserConfig
from harvest_localiser.pipeline import LocaliserPipeline

from .test_pipeline import CAM, HOME_Q, MS, frame_msg, joint_msg


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _run(offset_ms: float, latency_ms: float = 20.0, n: int = 30) -> ClockMonitor:
    """Joint states at 100 Hz on the robot clock; frames at 10 Hz captured on a clock ``offset_ms`` away
    and delivered ``latency_ms`` after capture."""
    clock = FakeClock()
    mon = ClockMonitor(clock=clock)
    robot0 = 5_000 * MS
    for k in range(n * 10):
        clock.t = 100.0 + k * 0.01
        mon.on_joint_state(robot0 + k * 10 * MS)
        if k % 10 == 5:
            capture_robot_ns = robot0 + k * 10 * MS - int(latency_ms * MS)
            mon.on_frame(capture_robot_ns + int(offset_ms * MS))
    return mon


def test_synchronised_clocks_show_only_the_latency() -> None:
    mon = _run(0.0, latency_ms=20.0)
    assert abs(mon.offset_ns / MS - -20.0) < 1.0
    assert mon.verdict(0.05) == ("ok", "")


def test_a_camera_clock_ahead_is_reported() -> None:
    mon = _run(+250.0)
    assert abs(mon.offset_ns / MS - 230.0) < 1.0
    state, sentence = mon.verdict(0.05)
    assert state == "ahead" and "230.0 ms ahead" in sentence and "chrony" in sentence


def test_a_camera_clock_behind_is_reported() -> None:
    mon = _run(-(CLOCK_LAG_S * 1e3 + 300.0))
    state, sentence = mon.verdict(0.05)
    assert state == "behind" and "after their stamps" in sentence and "chrony" in sentence


def test_frames_late_on_a_loaded_machine_are_not_blamed_on_a_clock() -> None:
    """One machine, one clock, frames delayed by load (0.6 to 1.5 s, the quickest 0.6 s): no clock warning."""
    clock = FakeClock()
    mon = ClockMonitor(clock=clock)
    robot0 = 5_000 * MS
    for k in range(300):
        clock.t = 100.0 + k * 0.01
        mon.on_joint_state(robot0 + k * 10 * MS)
        if k % 10 == 5:
            latency_ms = 600.0 + (k * 37) % 900
            mon.on_frame(robot0 + k * 10 * MS - int(latency_ms * MS))
    assert mon.offset_ns < -MAX_LATENCY_S * 1e9  # the median is beyond the capture-to-arrival bound
    assert mon.verdict(0.05) == ("late", "")


def test_no_estimate_without_joint_states() -> None:
    mon = ClockMonitor()
    mon.on_frame(123)
    assert mon.offset_ns is None and mon.verdict(0.05) == ("unknown", "")


def test_the_pipeline_feeds_the_monitor(kinematics) -> None:
    p = LocaliserPipeline(LocaliserConfig(), kinematics)
    import time

    now = time.time_ns()
    p.add_joint_state(joint_msg(HOME_Q, now))
    p.add_frame(
        frame_msg(np.full((CAM.height, CAM.width), 800, np.uint16), stamp_ns=now + 400 * MS)
    )  # a clock 400 ms ahead
    assert 300 < p.clock.offset_ns / MS <= 400  # minus the time between the two calls (a loaded box)
    assert p.clock.verdict(p.cfg.joint_window_s)[0] == "ahead"
