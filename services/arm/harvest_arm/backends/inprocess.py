"""A harvest_sim scene stepped in this process: the same MuJoCo physics as the sim service, without Zenoh.

Used by tests and benchmarks (and anything that wants a deterministic, faster-than-real-time robot). The
scene advances only inside :meth:`InProcessSimBackend.wait_state`, one control period per call, so the
robot clock is exactly the sim clock and a run is reproducible from its seed. Needs ``harvest-sim``
(the ``[inprocess]`` extra); imported only when this backend is built.
"""

from __future__ import annotations

import time

import numpy as np

from harvest_arm.backends.base import ArmBackend, RobotState
from harvest_arm.errors import BackendError, NoRobotState
from harvest_arm.planning import SampledTrajectory


class InProcessSimBackend(ArmBackend):
    name = "inprocess"

    def __init__(self, scene, control_period_s: float = 0.01) -> None:
        self.scene = scene
        self.steps_per_period = max(1, int(round(control_period_s / scene.timestep_s)))
        self.connected = False
        self.sent: list[SampledTrajectory] = []  # what was commanded, for inspection
        self.stops = 0
        self.on_period = None  # optional hook called after each period (tests)

    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        if self.connected:
            self.stop()
        self.connected = False

    def _state(self) -> RobotState:
        s = self.scene.joint_state()
        return RobotState(
            int(s.stamp_ns),
            np.asarray(s.position_rad, float),
            np.asarray(s.velocity_rad_s, float),
            float(s.gripper_width_m),
            bool(s.gripper_grasped),
            time.monotonic(),
        )

    def read_state(self, max_age_s: float | None = None) -> RobotState:
        if not self.connected:
            raise NoRobotState("in-process backend not connected")
        return self._state()

    def wait_state(self, newer_than_ns: int, timeout_s: float) -> RobotState:
        if not self.connected:
            raise NoRobotState("in-process backend not connected")
        while self.scene.time_ns <= newer_than_ns:
            self.scene.step(self.steps_per_period)
            if self.on_period is not None:
                self.on_period(self)
        return self._state()

    def send_trajectory(self, trajectory: SampledTrajectory) -> None:
        from harvest_sim.trajectory import JointTrajectory

        try:
            self.scene.set_trajectory(
                JointTrajectory.create(trajectory.times_s, trajectory.positions, trajectory.velocities)
            )
        except ValueError as exc:
            raise BackendError(f"sim refused the trajectory: {exc}") from exc
        self.sent.append(trajectory)

    def stop(self, q_hold: np.ndarray | None = None) -> None:
        self.stops += 1
        q = self.scene.joint_positions() if q_hold is None else np.asarray(q_hold, dtype=float)
        self.scene.set_joint_targets(q)

    def gripper(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        self.scene.set_gripper(width_m, speed_m_s, force_n)
