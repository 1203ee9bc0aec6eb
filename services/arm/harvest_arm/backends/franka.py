"""Real Franka Panda through pylibfranka (the ``[franka]`` extra; imported only when this backend is built).

Thin on purpose (it cannot be tested without the robot): a 1 kHz thread runs libfranka's joint-position
control loop and plays the current :class:`SampledTrajectory` (linear between its samples, so the motion
generator sees the same jerk-limited profile); ``stop`` swaps in a hold of the measured position; the
Franka Hand is driven with ``Gripper.move`` / ``Gripper.grasp`` in a worker thread. States are stamped with
the UTC wall clock (docs/conventions.md: robot clock on hardware). libfranka's own reflexes (joint/Cartesian
limits, collision thresholds) stay active underneath our checks.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from harvest_arm.backends.base import ArmBackend, RobotState
from harvest_arm.errors import BackendError, NoRobotState
from harvest_arm.planning import SampledTrajectory

log = logging.getLogger(__name__)


class FrankaBackend(ArmBackend):
    name = "franka"

    def __init__(self, robot_ip: str, use_hand: bool = True) -> None:
        try:
            import pylibfranka  # noqa: F401
        except ImportError as exc:
            raise BackendError("backend 'franka' needs pylibfranka: pip install 'harvest-arm[franka]'") from exc
        self.robot_ip = robot_ip
        self.use_hand = use_hand
        self._lock = threading.Condition()
        self._latest: RobotState | None = None
        self._traj: SampledTrajectory | None = None
        self._traj_t0: float | None = None
        self._hold: np.ndarray | None = None
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self._width, self._grasped = 0.0, False
        self._hand_busy = threading.Event()
        self.robot: Any = None  # pylibfranka Robot and Gripper, created by connect()
        self.hand: Any = None
        self.error: str = ""

    def connect(self) -> None:
        import pylibfranka as plf

        self.robot = plf.Robot(self.robot_ip)
        if self.use_hand:
            self.hand = plf.Gripper(self.robot_ip)
            gs = self.hand.read_once()
            self._width, self._grasped = float(gs.width), bool(gs.is_grasped)
        self._running.set()
        self._thread = threading.Thread(target=self._control_loop, name="franka-control", daemon=True)
        self._thread.start()

    def disconnect(self) -> None:
        self._running.clear()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self.robot is not None:
            try:
                self.robot.stop()
            except Exception:
                log.exception("robot.stop failed")

    def _control_loop(self) -> None:
        import pylibfranka as plf

        try:
            ctrl = self.robot.start_joint_position_control(plf.ControllerMode.JointImpedance)
            t = 0.0
            while self._running.is_set():
                state, period = ctrl.readOnce()
                t += period.to_sec()
                q = np.array(state.q)
                with self._lock:
                    self._latest = RobotState(
                        time.time_ns(),
                        q,
                        np.array(state.dq),
                        self._width,
                        self._grasped,
                        time.monotonic(),
                        self._hand_busy.is_set(),
                    )
                    if self._hold is None:
                        self._hold = q
                    if self._traj is not None:
                        if self._traj_t0 is None:
                            self._traj_t0 = t
                        q_cmd = self._traj.sample(t - self._traj_t0)
                    else:
                        q_cmd = self._hold
                    self._lock.notify_all()
                ctrl.writeOnce(plf.JointPositions(q_cmd.tolist()))
        except Exception as exc:  # libfranka reflex or network error: the arm is stopped by the controller
            self.error = f"{type(exc).__name__}: {exc}"
            log.error("franka control loop ended: %s", self.error)
            self._running.clear()

    def read_state(self, max_age_s: float | None = None) -> RobotState:
        with self._lock:
            st = self._latest
        if st is None or not self._running.is_set():
            raise NoRobotState(f"no state from the Franka at {self.robot_ip} {self.error}".strip())
        if max_age_s is not None and time.monotonic() - st.received_monotonic_s > max_age_s:
            raise NoRobotState(f"Franka state is {time.monotonic() - st.received_monotonic_s:.3f} s old")
        return st

    def wait_state(self, newer_than_ns: int, timeout_s: float) -> RobotState:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while self._latest is None or self._latest.stamp_ns <= newer_than_ns:
                left = deadline - time.monotonic()
                if left <= 0 or not self._running.is_set():
                    raise NoRobotState(f"no fresh Franka state within {timeout_s * 1000:.0f} ms {self.error}".strip())
                self._lock.wait(left)
            return self._latest

    def send_trajectory(self, trajectory: SampledTrajectory) -> None:
        if not self._running.is_set():
            raise BackendError(f"Franka control loop not running {self.error}".strip())
        with self._lock:
            self._traj, self._traj_t0 = trajectory, None

    def stop(self, q_hold: np.ndarray | None = None) -> None:
        with self._lock:
            self._hold = (
                np.asarray(q_hold, float)
                if q_hold is not None
                else (self._latest.q if self._latest is not None else None)
            )
            self._traj = None

    def gripper(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        if self.hand is None:
            raise BackendError("no Franka Hand configured (use the serial gripper)")

        def run() -> None:
            self._hand_busy.set()
            try:
                if width_m < self._width:  # closing: grasp with force, any width down to width_m
                    ok = self.hand.grasp(width_m, speed_m_s, force_n, 0.005, 0.1)
                else:
                    ok = self.hand.move(width_m, speed_m_s)
                gs = self.hand.read_once()
                self._width, self._grasped = float(gs.width), bool(gs.is_grasped and ok)
            except Exception as exc:
                log.error("Franka Hand command failed: %s", exc)
            finally:
                self._hand_busy.clear()

        threading.Thread(target=run, name="franka-hand", daemon=True).start()
