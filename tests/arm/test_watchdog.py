"""The arm's side of the robot watchdog: the motion monitor reports a stall, so the service withholds its
heartbeat while a trajectory plays unmonitored (a fake backend; no Zenoh, no simulator)."""

from __future__ import annotations

import threading
import time

import numpy as np

from harvest_arm.backends.base import ArmBackend, RobotState
from harvest_arm.config import ArmConfig
from harvest_arm.primitive import HarvestPrimitive
from tests.helpers import wait_until


class StuckMonitorBackend(ArmBackend):
    """States at 100 Hz until ``stick`` is set; then ``wait_state`` hangs past its timeout (a deadlocked
    monitor: the deadman cannot fire, because the monitor itself is what is stuck)."""

    def __init__(self, q: np.ndarray) -> None:
        self.q = q
        self.stamp_ns = 1_000_000_000
        self.stick = threading.Event()
        self.release = threading.Event()
        self.sent: list = []

    def _state(self) -> RobotState:
        return RobotState(self.stamp_ns, self.q, np.zeros(7), 0.08, False, time.monotonic())

    def connect(self) -> None:
        pass

    def disconnect(self) -> None:
        pass

    def read_state(self, max_age_s=None) -> RobotState:
        return self._state()

    def wait_state(self, newer_than_ns: int, timeout_s: float) -> RobotState:
        if self.stick.is_set():
            self.release.wait(30.0)
        time.sleep(0.01)  # a state every 10 ms, as the robot sends them
        self.stamp_ns = max(self.stamp_ns, newer_than_ns) + 10_000_000
        return self._state()

    def send_trajectory(self, trajectory) -> None:
        self.sent.append(trajectory)

    def stop(self, q_hold=None) -> None:
        pass

    def gripper(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        pass


def test_a_stuck_motion_monitor_reports_its_stall(kin):
    cfg = ArmConfig(deadman_ms=100.0)
    prim = HarvestPrimitive(cfg, StuckMonitorBackend(np.zeros(7)), kinematics=kin)
    backend = prim.backend
    backend.q = prim.home_q.copy()
    assert prim.monitor_stall_s() == 0.0  # no motion: nothing to monitor
    goal = prim.home_q + np.array([0.3, 0, 0, 0, 0, 0, 0])
    errors: list[BaseException] = []

    def move() -> None:
        try:
            prim.move_joints(goal)
        except Exception as exc:  # the fake never reaches the goal: a timeout or tracking error ends it
            errors.append(exc)

    t = threading.Thread(target=move, daemon=True)
    t.start()
    wait_until(lambda: backend.sent, 10.0, "the trajectory sent")
    time.sleep(0.05)  # a window of states flowing: the stall stays below the deadman
    assert prim.monitor_stall_s() < prim.deadman_s  # states handled every 10 ms
    backend.stick.set()
    wait_until(lambda: prim.monitor_stall_s() > prim.deadman_s, 5.0, "the stall reported")
    backend.release.set()
    t.join(10.0)
    assert not t.is_alive()
    assert prim.monitor_stall_s() == 0.0  # the motion is over (failed: the fake robot never moves)
