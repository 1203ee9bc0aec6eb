"""Real Franka robot through pylibfranka (the ``[franka]`` extra; imported only when this backend connects).

pylibfranka 0.21.3 is pinned (requirements/constraints.txt). It embeds libfranka 0.21, which speaks to a
**Franka Research 3** whose system image the libfranka compatibility table lists for 0.21 (a mismatch fails
at connect with libfranka's IncompatibleVersionException). The paper's robot is a Franka Emika Robot
("Panda", FER): it accepts only libfranka < 0.10 (0.9.2 for system 4.2.x), which has no pylibfranka — on a FER
this backend cannot connect (see docs/hardware.md).

One thread owns the robot. While it controls, it runs libfranka's 1 kHz joint-position loop
(``readOnce`` / ``writeOnce``) and plays the current :class:`SampledTrajectory` (linear between its 10 ms
samples, so the motion generator sees the planner's jerk-limited profile); ``stop`` swaps in a hold of the
measured position. Every state is stamped with the UTC wall clock on arrival (the robot clock on hardware,
docs/conventions.md) and kept as the latest; the service publishes it as ``arm/joint_state`` at 200 Hz
(``publishes_joint_state``). When libfranka ends the loop (a reflex, a limit, a lost connection, the user
stop), the error is mapped to our failure reason (:mod:`franka_errors`), raised once to whoever is waiting
for a state of the motion in progress, and the thread switches to reading states with ``read_once``; after
``RECOVERY_DELAY_S`` it calls ``automatic_error_recovery`` and restarts control holding the measured position
(no motion until the next trajectory). libfranka's own reflexes stay active underneath our checks.

The robot-side watchdog runs in that loop too: the service loop beats :attr:`FrankaBackend.watchdog` (with its
Zenoh heartbeat); while a trajectory plays, no beat for ``watchdog_s`` holds the measured position, fails the
motion (``FAILURE_ABORTED "robot-side watchdog: ..."``) and refuses trajectories until the loop beats again.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
from typing import Any

import numpy as np

from harvest_arm.backends.base import ArmBackend, RobotState
from harvest_arm.backends.franka_errors import franka_error
from harvest_arm.errors import Aborted, ArmError, BackendError, LimitViolation, NoRobotState
from harvest_arm.limits import FRANKA
from harvest_arm.planning import SampledTrajectory
from harvest_core.heartbeat import HeartbeatWatchdog
from harvest_core.motion import LINEAR, PANDA_EXACT, motion_problem

log = logging.getLogger(__name__)

RECOVERY_DELAY_S = 0.5  # after a reflex: let the failure be reported, then recover and hold
CONTROL_PERIOD_S = 0.001  # libfranka's loop: the robot side's control period


def trajectory_violation(traj: SampledTrajectory, q_now: np.ndarray | None) -> str | None:
    """Why the robot must not play ``traj`` as this backend plays it (linear between samples, its first sample
    at the next 1 kHz cycle), or None: the whole motion from ``q_now`` (the position the robot is commanded to
    now), its first step included whatever the first sample's time, then positions, velocities, accelerations
    and jerks of the samples (:func:`harvest_core.motion.motion_problem`, no tolerance: nothing is interpolated
    past them)."""
    q = np.asarray(traj.positions, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(FRANKA.q_min):
        return f"malformed positions {q.shape}"
    start = q[0] if q_now is None else q_now
    return motion_problem(traj.times_s, q, None, start, PANDA_EXACT, step_s=CONTROL_PERIOD_S, interpolation=LINEAR)


def first_step_violation(q_first: np.ndarray, q_cmd: np.ndarray) -> str | None:
    """The same first step, checked again in the control loop where the trajectory starts (the commanded
    position may have moved since :meth:`FrankaBackend.send_trajectory` checked it)."""
    step = np.abs(np.asarray(q_first, float) - q_cmd)
    fast = step > PANDA_EXACT.v_max * (1 + PANDA_EXACT.velocity_tol) * CONTROL_PERIOD_S
    if not fast.any():
        return None
    j = int(np.argmax(fast))
    return f"joint {j + 1}: the first step from the commanded position is {step[j]:.4f} rad in one 1 ms period"


IDLE_READ_PERIOD_S = 0.002
CONNECT_TIMEOUT_S = 2.0  # state reads while not controlling (after an error)


def _module():
    try:
        import pylibfranka
    except ImportError as exc:
        raise BackendError("backend 'franka' needs pylibfranka: pip install 'harvest-arm[franka]'") from exc
    return pylibfranka


class FrankaBackend(ArmBackend):
    name = "franka"
    publishes_joint_state = True  # the service relays read_state() as arm/joint_state

    def __init__(self, robot_ip: str, use_hand: bool = True, realtime: bool = True, watchdog_s: float = 0.5) -> None:
        self.robot_ip = robot_ip
        # The robot-side watchdog, in the 1 kHz loop: the service loop beats it (ArmConfig.heartbeat_period_s);
        # no beat for watchdog_s while a trajectory plays holds the robot (armed by the first beat).
        self._watchdog = HeartbeatWatchdog("the arm service loop", watchdog_s)
        self.watchdog = self._watchdog
        self.watchdog_stops = 0
        self.use_hand = use_hand
        self.realtime = realtime
        self._lock = threading.Condition()
        self._latest: RobotState | None = None
        self._traj: SampledTrajectory | None = None
        self._traj_t0: float | None = None
        self._hold: np.ndarray | None = None
        self._q_cmd: np.ndarray | None = None  # the position last written to the robot
        self._running = threading.Event()
        self._thread: threading.Thread | None = None
        self._width, self._grasped, self._max_width = 0.0, False, 0.08
        self._hand_busy = threading.Event()
        self._motion = 0  # counts trajectories sent; a failure belongs to the motion in progress
        self._failure: ArmError | None = None  # the last libfranka error, mapped
        self._failure_motion = -1
        self._failure_raised = True
        self.failures: list[str] = []  # every mapped failure, for health and tests
        self.control_periods = 0
        self._controlling = False  # libfranka's loop is running (False after an error, until recovered)
        self.robot: Any = None  # pylibfranka Robot and Gripper, created by connect()
        self.hand: Any = None
        self._plf: Any = None
        self.error: str = ""

    # ---- connection ----------------------------------------------------------------------------------
    def connect(self) -> None:
        plf = _module()
        self._plf = plf
        cfg = plf.RealtimeConfig.kEnforce if self.realtime else plf.RealtimeConfig.kIgnore
        try:
            self.robot = plf.Robot(self.robot_ip, cfg)
            if self.use_hand:
                self.hand = plf.Gripper(self.robot_ip)
                gs = self.hand.read_once()
                self._width, self._grasped = float(gs.width), bool(gs.is_grasped)
                self._max_width = float(gs.max_width) or self._max_width
        except Exception as exc:
            raise BackendError(f"cannot connect to the Franka at {self.robot_ip}: {type(exc).__name__}: {exc}") from exc
        self._running.set()
        self._thread = threading.Thread(target=self._own_robot, name="franka-control", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        with self._lock:  # connected means states flow
            while self._latest is None and time.monotonic() < deadline:
                self._lock.wait(0.05)
            if self._latest is None:
                raise BackendError(f"no state from the Franka at {self.robot_ip} within {CONNECT_TIMEOUT_S:g} s")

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

    # ---- the robot thread ----------------------------------------------------------------------------
    def _publish(self, state) -> np.ndarray:
        q = np.array(state.q, dtype=float)
        with self._lock:
            self._latest = RobotState(
                time.time_ns(),
                q,
                np.array(state.dq, dtype=float),
                self._width,
                self._grasped,
                time.monotonic(),
                self._hand_busy.is_set(),
            )
            self._lock.notify_all()
        return q

    def _control(self) -> None:
        """libfranka's 1 kHz loop; returns on disconnect, raises what libfranka raises."""
        plf = self._plf
        ctrl = self.robot.start_joint_position_control(plf.ControllerMode.JointImpedance)
        self._controlling = True
        t = 0.0
        first = True
        while self._running.is_set():
            state, period = ctrl.readOnce()
            t += period.to_sec()
            q = self._publish(state)
            self.control_periods += 1
            with self._lock:
                if first or self._hold is None:
                    self._hold, first = q, False
                if self._traj is not None and (why := self._watchdog.check()) is not None:
                    self._watchdog_stop(q, why)
                if self._traj is not None and self._traj_t0 is None and self._q_cmd is not None:
                    if (why := first_step_violation(self._traj.positions[0], self._q_cmd)) is not None:
                        self._refuse_start(why)
                if self._traj is not None:
                    if self._traj_t0 is None:
                        self._traj_t0 = t
                    q_cmd = self._traj.sample(t - self._traj_t0)
                else:
                    q_cmd = self._hold
                self._q_cmd = np.asarray(q_cmd, dtype=float)
            ctrl.writeOnce(plf.JointPositions(self._q_cmd.tolist()))

    def _refuse_start(self, why: str) -> None:
        """Inside the lock: a trajectory whose first step is too large where it starts: hold, fail the motion."""
        self._traj, self._hold = None, self._q_cmd
        err = LimitViolation(f"trajectory refused by the robot side: {why}")
        self._failure, self._failure_motion, self._failure_raised = err, self._motion, False
        self.failures.append(str(err))
        self._lock.notify_all()
        log.error("franka: %s; holding position", err)

    def _watchdog_stop(self, q: np.ndarray, why: str) -> None:
        """Inside the lock: hold the measured position; the motion in progress fails with the reason."""
        self._traj, self._hold = None, q
        err = Aborted(f"robot-side watchdog: {why}")
        self._failure, self._failure_motion, self._failure_raised = err, self._motion, False
        self.failures.append(str(err))
        self.watchdog_stops += 1
        self._lock.notify_all()
        log.error("franka: %s; holding position", err)

    def _fail(self, exc: BaseException) -> None:
        state = None
        try:
            state = self.robot.read_once()
        except Exception:  # the connection may be gone too
            pass
        err = franka_error(exc, state)
        self._controlling = False
        with self._lock:
            self._failure, self._failure_motion, self._failure_raised = err, self._motion, False
            self._traj, self._hold, self._q_cmd = None, None, None  # control restarts from the measured position
            self.error = str(err)
            self.failures.append(str(err))
            self._lock.notify_all()
        log.error("franka control loop ended: %s", err)

    def _read_until_recovered(self) -> None:
        """Keep states flowing with read_once, then recover from the reflex and return to control."""
        t_fail = time.monotonic()
        while self._running.is_set():
            try:
                self._publish(self.robot.read_once())
            except Exception as exc:  # still no connection: the deadman (read_state age) reports it
                log.debug("read_once failed: %s", exc)
                time.sleep(0.1)
                continue
            if time.monotonic() - t_fail >= RECOVERY_DELAY_S:
                try:
                    self.robot.automatic_error_recovery()
                    log.info("franka: automatic error recovery done; holding position")
                    return
                except Exception as exc:  # e.g. the user stop is still pressed
                    log.warning("franka: automatic error recovery failed: %s", exc)
                    t_fail = time.monotonic()
            time.sleep(IDLE_READ_PERIOD_S)

    def _own_robot(self) -> None:
        while self._running.is_set():
            try:
                self._control()
            except Exception as exc:  # libfranka reflex, limit, network error: the controller stopped the arm
                self._fail(exc)
                self._read_until_recovered()

    # ---- ArmBackend ----------------------------------------------------------------------------------
    def _raise_failure(self) -> None:
        """Inside the lock: the failure of the motion in progress, once."""
        if self._failure is not None and not self._failure_raised and self._failure_motion == self._motion:
            self._failure_raised = True
            raise self._failure

    def _raise_failure_any(self) -> None:
        """Inside the lock: an unreported failure, whichever motion it ended (e.g. a reflex while holding)."""
        if self._failure is not None and not self._failure_raised:
            self._failure_raised = True
            raise self._failure

    def read_state(self, max_age_s: float | None = None) -> RobotState:
        with self._lock:
            st = self._latest
        if st is None or not self._running.is_set():
            raise NoRobotState(f"no state from the Franka at {self.robot_ip} {self.error}".strip())
        if max_age_s is not None and time.monotonic() - st.received_monotonic_s > max_age_s:
            raise NoRobotState(f"Franka state is {time.monotonic() - st.received_monotonic_s:.3f} s old {self.error}")
        return st

    def wait_state(self, newer_than_ns: int, timeout_s: float) -> RobotState:
        deadline = time.monotonic() + timeout_s
        with self._lock:
            while True:
                self._raise_failure()
                if self._latest is not None and self._latest.stamp_ns > newer_than_ns:
                    return self._latest
                left = deadline - time.monotonic()
                if left <= 0 or not self._running.is_set():
                    raise NoRobotState(f"no fresh Franka state within {timeout_s * 1000:.0f} ms {self.error}".strip())
                self._lock.wait(left)

    def send_trajectory(self, trajectory: SampledTrajectory) -> None:
        if not self._running.is_set():
            raise BackendError(f"Franka backend not connected {self.error}".strip())
        if not self._controlling:  # a reflex while holding, not recovered yet: refuse rather than not move
            with self._lock:
                self._raise_failure_any()
            raise BackendError(f"Franka is recovering from an error, not controlling: {self.error}")
        # The robot side enforces the Panda's limits on the whole motion it plays, from the position it is
        # commanded to now (what libfranka's motion generator continues from), whatever the planner believed.
        with self._lock:
            q_now = self._q_cmd if self._q_cmd is not None else (self._latest.q if self._latest is not None else None)
        if q_now is not None and len(trajectory.times_s) and float(trajectory.times_s[0]) > 0:
            # played from the robot's position at rest to the first sample, as the check reads it
            trajectory = dataclasses.replace(
                trajectory,
                times_s=np.concatenate(([0.0], trajectory.times_s)),
                positions=np.vstack([q_now[None, :], trajectory.positions]),
                velocities=np.vstack([np.zeros((1, len(q_now))), trajectory.velocities]),
                accelerations=np.vstack([np.zeros((1, len(q_now))), trajectory.accelerations]),
            )
        why = trajectory_violation(trajectory, q_now)
        if why is not None:
            raise LimitViolation(
                f"trajectory {trajectory.label or ''} refused by the robot side: {why}".replace("  ", " ")
            )
        if self._watchdog.tripped:  # the loop that would monitor this motion has not beaten since the stop
            raise Aborted(f"robot-side watchdog: {self._watchdog.last_reason}; waiting for the service loop")
        with self._lock:
            self._motion += 1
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
        width_m = float(min(max(width_m, 0.0), self._max_width))  # the Hand opens to max_width (80 mm)

        def run() -> None:
            try:
                if width_m < self._width:  # closing: grasp with force, any width down to width_m
                    ok = self.hand.grasp(width_m, speed_m_s, force_n, 0.005, self._max_width)
                else:
                    ok = self.hand.move(width_m, speed_m_s)
                gs = self.hand.read_once()
                self._width, self._grasped = float(gs.width), bool(gs.is_grasped and ok)
            except Exception as exc:
                log.error("Franka Hand command failed: %s", exc)
                self.failures.append(f"hand: {type(exc).__name__}: {exc}")
            finally:
                self._hand_busy.clear()

        self._hand_busy.set()  # before the thread starts: the next state already says busy
        threading.Thread(target=run, name="franka-hand", daemon=True).start()
