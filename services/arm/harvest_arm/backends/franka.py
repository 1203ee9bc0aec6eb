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
import multiprocessing
import sys
import threading
import time
from typing import Any

import numpy as np

from harvest_arm.backends.base import ArmBackend, RobotState
from harvest_arm.backends.franka_errors import franka_error, is_network_error
from harvest_arm.errors import Aborted, ArmError, BackendError, LimitViolation, NoRobotState
from harvest_arm.planning import SampledTrajectory
from harvest_core.heartbeat import HeartbeatWatchdog
from harvest_core.motion import LINEAR, PANDA_EXACT, MotionLimits, motion_problem
from harvest_core.robot import N_JOINTS, robot_limits

log = logging.getLogger(__name__)

RECOVERY_DELAY_S = 0.5  # after a reflex: let the failure be reported, then recover and hold
CONTROL_PERIOD_S = 0.001  # libfranka's loop: the robot side's control period
# A cycle that comes this long after the previous one (the process was stopped or starved) does not play on: the
# trajectory's time jumped by the gap and its next sample would be a step of the whole gap's motion. The robot
# holds its measured position and the motion fails (a real Control unit has raised a communication reflex).
# The service sets it to its deadman (ArmConfig.deadman_ms): the same bound on a silent robot and a silent loop.
STALL_HOLD_S = 0.25
# pylibfranka's readOnce holds the GIL while it waits for the robot's next state: the service's other threads
# (joint-state relay, planning, Zenoh callbacks) then run only in the loop's gaps, and a CPU-bound one (planning)
# holds the GIL for Python's whole switch interval (5 ms) and the loop misses cycles. Measured against franky-sim
# with a CPU-bound thread beside the loop (docs/hardware.md): p99 period 40 ms and 74 % of cycles missed as is;
# with the two settings below, p99 4.2 ms, none missed, and the other threads at full speed. The loop sleeps
# (GIL released) after each command until YIELD_UNTIL_S after the state's arrival, and the process's switch
# interval is SWITCH_INTERVAL_S, so the loop gets the GIL back in time for the next state.
YIELD_UNTIL_S = 0.0007
# The trajectory plays on the robot's clock (libfranka's period: the jitter of the PC's scheduling never reaches
# the commanded velocity). The states are stamped on the PC's UTC clock, which the arm's monitor compares with
# the trajectory. On a robot the two clocks run together; a simulator on a loaded machine (franky-sim) runs
# slower than real time, and the motion would lag its reference without bound. A lag beyond CLOCK_DEADBAND_S is
# taken up gently (CLOCK_GAIN of it per cycle, at most CLOCK_MAX_RATE periods more per period).
CLOCK_DEADBAND_S = 0.005
CLOCK_GAIN = 0.05
CLOCK_MAX_RATE = 0.5
# A lag beyond this is a stall, not a slow clock: the trajectory does not fast-forward through it (the stall
# bound and the deadman handle a stall); the wall clock is re-anchored instead.
CLOCK_MAX_LAG_S = 0.1
# A connection silent this long (libfranka's NetworkException) is opened anew. Not sooner: pylibfranka's connect
# holds the GIL until the robot answers or libfranka gives up, and nothing else in the process runs meanwhile.
RECONNECT_AFTER_S = 3.0
READ_RETRY_S = 0.5  # between failed reads: each one holds the GIL for libfranka's receive timeout
SWITCH_INTERVAL_S = 0.0002


def exact_limits(robot_model: str) -> MotionLimits:
    """``robot_model``'s published limits with no tolerance (the samples are played exactly, linearly)."""
    m = robot_limits(robot_model)
    return dataclasses.replace(PANDA_EXACT, q_min=m.q_min, q_max=m.q_max, v_max=m.v_max, a_max=m.a_max, j_max=m.j_max)


def trajectory_violation(
    traj: SampledTrajectory, q_now: np.ndarray | None, limits: MotionLimits = PANDA_EXACT
) -> str | None:
    """Why the robot must not play ``traj`` as this backend plays it (linear between samples, its first sample
    at the next 1 kHz cycle), or None: the whole motion from ``q_now`` (the position the robot is commanded to
    now), its first step included whatever the first sample's time, then positions, velocities, accelerations
    and jerks of the samples (:func:`harvest_core.motion.motion_problem`, no tolerance: nothing is interpolated
    past them)."""
    q = np.asarray(traj.positions, dtype=float)
    if q.ndim != 2 or q.shape[1] != N_JOINTS:
        return f"malformed positions {q.shape}"
    start = q[0] if q_now is None else q_now
    return motion_problem(traj.times_s, q, None, start, limits, step_s=CONTROL_PERIOD_S, interpolation=LINEAR)


# A trajectory planned from the measured position starts where the robot *is*; libfranka continues from where it
# is *commanded* (the two differ by the joint servo's error: mrad under gravity). An offset up to BLEND_MAX_RAD is
# blended out of the start over BLEND_S (a quintic smoothstep) instead of being played as one step.
BLEND_MAX_RAD = 0.02
BLEND_S = 0.3


def blend_start(traj: SampledTrajectory, q_cmd: np.ndarray) -> SampledTrajectory:
    """``traj`` starting at ``q_cmd`` instead of its first sample, when it starts now (t = 0) within
    ``BLEND_MAX_RAD`` of it; else ``traj`` unchanged (the checks judge it as sent)."""
    times = np.asarray(traj.times_s, dtype=float)
    q = np.asarray(traj.positions, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(q_cmd) or not len(times) or times[0] > 0:
        return traj
    offset = np.asarray(q_cmd, float) - q[0]
    if not np.all(np.isfinite(offset)) or float(np.max(np.abs(offset))) > BLEND_MAX_RAD or not offset.any():
        return traj
    span = min(BLEND_S, float(times[-1] - times[0]))
    if span <= 0:
        return traj
    s = np.clip((times - times[0]) / span, 0.0, 1.0)
    w = 1.0 - s**3 * (10.0 - 15.0 * s + 6.0 * s**2)
    return dataclasses.replace(traj, positions=q + w[:, None] * offset[None, :])


def first_step_violation(q_first: np.ndarray, q_cmd: np.ndarray, limits: MotionLimits = PANDA_EXACT) -> str | None:
    """The same first step, checked again in the control loop where the trajectory starts (the commanded
    position may have moved since :meth:`FrankaBackend.send_trajectory` checked it)."""
    step = np.abs(np.asarray(q_first, float) - q_cmd)
    fast = step > limits.v_max * (1 + limits.velocity_tol) * CONTROL_PERIOD_S
    if not fast.any():
        return None
    j = int(np.argmax(fast))
    return f"joint {j + 1}: the first step from the commanded position is {step[j]:.4f} rad in one 1 ms period"


IDLE_READ_PERIOD_S = 0.002  # state reads while not controlling (after an error)
CONNECT_TIMEOUT_S = 2.0
LOOP_WINDOW = 60_000  # the control loop's last periods kept for its statistics (60 s at 1 kHz)
# libfranka's start-up errors and what fixes them (the error text keeps libfranka's own reason).
CONNECT_FIXES = (
    (
        "Incompatible library version",
        "the robot's system image needs another libfranka than the pinned pylibfranka (libfranka 0.21, protocol "
        "version 10): update the image or pick the libfranka its server version needs from Franka's table "
        "(frankarobotics.github.io/docs/libfranka/docs/compatibility_with_images.html); a FER Panda speaks only "
        "libfranka < 0.10 and cannot run this backend (docs/hardware.md, versions)",
    ),
    (
        "refused",
        "activate FCI in Desk (and install the FCI feature), release the user stop and unlock the joints; check "
        "franka_ip (docs/hardware.md, bring-up)",
    ),
    (
        "Realtime",
        "run on a PREEMPT_RT kernel with real-time priority for the user (docs/hardware.md, real-time needs); "
        "franka_realtime = false only against a simulator",
    ),
    (
        "",
        "check franka_ip, the direct Ethernet link to the Control unit and that FCI is active in Desk "
        "(docs/hardware.md, bring-up)",
    ),
)


def connect_error(
    robot_ip: str, exc: BaseException, fixes: tuple[tuple[str, str], ...] = CONNECT_FIXES
) -> BackendError:
    """The start-up failure with libfranka's reason and what fixes it (``fixes``: the backend's table)."""
    text = f"{type(exc).__name__}: {exc}"
    fix = next(f for key, f in fixes if key in text or key in type(exc).__name__)
    return BackendError(f"cannot connect to the Franka at {robot_ip}: {text} -- fix: {fix}")


# The collision reflex thresholds set at connect (libfranka's examples' values: joint torques in Nm, Cartesian
# forces in N and torques in Nm; a contact beyond the upper ones raises the collision reflex -> FAILURE_ABORTED).
# The low end of the harvesting contact (a fruit detached from a low-resistance fixture) stays below them;
# tune on the robot (docs/hardware.md, FR3 bring-up).
COLLISION_TORQUE_NM = (20.0, 20.0, 18.0, 18.0, 16.0, 14.0, 12.0)
COLLISION_FORCE_N = (20.0, 20.0, 20.0, 25.0, 25.0, 25.0)
HAND_REPLY_TIMEOUT_S = 60.0  # a Franka Hand command's reply (a move of the whole 80 mm at 5 mm/s is 16 s)


def _hand_server(robot_ip: str, conn, module: str = "pylibfranka") -> None:
    """The Franka Hand in its own process. pylibfranka's Gripper calls block for the whole finger motion holding
    the GIL: in the arm's process a grasp stopped the 1 kHz loop for its whole duration (0.8 s against franky-sim,
    a communication reflex on a robot). Replies ("ok", width, is_grasped, max_width, success) or ("error", text)."""
    try:
        import importlib

        hand = importlib.import_module(module).Gripper(robot_ip)
        gs = hand.read_once()
        conn.send(("ok", float(gs.width), bool(gs.is_grasped), float(gs.max_width), True))
    except Exception as exc:
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg[0] == "close":
            return
        try:
            ok = hand.grasp(*msg[1:]) if msg[0] == "grasp" else hand.move(*msg[1:]) if msg[0] == "move" else True
            gs = hand.read_once()
            conn.send(("ok", float(gs.width), bool(gs.is_grasped), float(gs.max_width), bool(ok)))
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))


class HandProcess:
    """The Franka Hand behind :func:`_hand_server` in a child process (spawned: no inherited threads)."""

    def __init__(self, robot_ip: str, module: str = "pylibfranka") -> None:
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_hand_server, args=(robot_ip, child, module), name="franka-hand", daemon=True)
        self._proc.start()
        child.close()
        self._lock = threading.Lock()

    def call(self, *msg, timeout_s: float = HAND_REPLY_TIMEOUT_S) -> tuple[float, bool, float, bool]:
        """Send a command ("grasp", ...), ("move", ...) or ("read",) and wait for the hand's state after it."""
        with self._lock:
            if msg:
                self._conn.send(msg)
            if not self._conn.poll(timeout_s):
                raise BackendError(f"no reply from the Franka Hand within {timeout_s:g} s")
            reply = self._conn.recv()
        if reply[0] == "error":
            raise BackendError(reply[1])
        _, width, grasped, max_width, ok = reply
        return width, grasped, max_width, ok

    def close(self) -> None:
        try:
            self._conn.send(("close",))
        except (OSError, ValueError):
            pass
        self._proc.join(timeout=2.0)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join(timeout=2.0)


def _module():
    try:
        import pylibfranka
    except ImportError as exc:
        raise BackendError("backend 'franka' needs pylibfranka: pip install 'harvest-arm[franka]'") from exc
    return pylibfranka


class FrankaBackend(ArmBackend):
    name = "franka"
    publishes_joint_state = True  # the service relays read_state() as arm/joint_state
    # The Franka Hand in a child process (HandProcess); in this process only for the pylibfranka stand-in.
    hand_in_process = False
    library = "pylibfranka"  # the module whose Robot and Gripper this backend drives
    connect_fixes: tuple[tuple[str, str], ...] = CONNECT_FIXES

    def __init__(
        self,
        robot_ip: str,
        use_hand: bool = True,
        realtime: bool = True,
        watchdog_s: float = 0.5,
        stall_s: float = STALL_HOLD_S,
        robot_model: str = "fr3",
    ) -> None:
        self.robot_ip = robot_ip
        # the robot side checks every trajectory against the published limits of the robot it drives
        self.limits = exact_limits(robot_model)
        self.stall_s = stall_s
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
        # The control loop's timing: wall-clock gaps between readOnce returns (the last LOOP_WINDOW), cycles the
        # robot's clock says were missed (libfranka's period > 1 ms), the lowest command success rate reported.
        self._gaps = np.zeros(LOOP_WINDOW)
        self._last_read_s: float | None = None
        self.late_cycles = 0
        self.missed_cycles = 0
        self.max_gap_s = 0.0
        self.min_success_rate = 1.0
        self.stall_stops = 0
        self.clock_catch_up_s = 0.0  # trajectory time added to follow the wall clock (a slow simulator)
        self._info: dict[str, str] = {}
        self._info_at = -1e9
        self._controlling = False  # libfranka's loop is running (False after an error, until recovered)
        self.robot: Any = None  # pylibfranka Robot and Gripper, created by connect()
        self.hand: Any = None
        self._plf: Any = None
        self.error: str = ""

    # ---- connection ----------------------------------------------------------------------------------
    def _load_library(self):
        return _module()

    def connect(self) -> None:
        plf = self._load_library()
        self._plf = plf
        cfg = plf.RealtimeConfig.kEnforce if self.realtime else plf.RealtimeConfig.kIgnore
        try:
            self.robot = plf.Robot(self.robot_ip, cfg)
            self.robot.set_collision_behavior(
                COLLISION_TORQUE_NM, COLLISION_TORQUE_NM, COLLISION_FORCE_N, COLLISION_FORCE_N
            )
            if self.use_hand and self.hand_in_process:
                self.hand = plf.Gripper(self.robot_ip)
                gs = self.hand.read_once()
                self._width, self._grasped = float(gs.width), bool(gs.is_grasped)
                self._max_width = float(gs.max_width) or self._max_width
            elif self.use_hand:
                self.hand = HandProcess(self.robot_ip, self.library)
                width, grasped, max_width, _ = self.hand.call(timeout_s=30.0)  # its start and first state
                self._width, self._grasped, self._max_width = width, grasped, max_width or self._max_width
        except Exception as exc:
            raise connect_error(self.robot_ip, exc, self.connect_fixes) from exc
        if sys.getswitchinterval() > SWITCH_INTERVAL_S:  # process-wide: the 1 kHz loop's GIL latency
            sys.setswitchinterval(SWITCH_INTERVAL_S)
        self._running.set()
        self._thread = threading.Thread(target=self._own_robot, name="franka-control", daemon=True)
        self._thread.start()
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        with self._lock:  # connected means states flow
            while self._latest is None and time.monotonic() < deadline:
                self._lock.wait(0.05)
            if self._latest is None:
                why = f": {self.error}" if self.error else ""
                raise BackendError(f"no state from the Franka at {self.robot_ip} within {CONNECT_TIMEOUT_S:g} s{why}")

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
        if isinstance(self.hand, HandProcess):
            self.hand.close()
            self.hand = None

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
        self._start_cycles()
        while self._running.is_set():
            state, period = ctrl.readOnce()
            t_read = time.monotonic()
            ctrl.writeOnce(plf.JointPositions(self._cycle(state, period.to_sec(), t_read).tolist()))
            if (pause := t_read + YIELD_UNTIL_S - time.monotonic()) > 0:
                time.sleep(pause)  # the GIL to the other threads until the next state is near

    def _start_cycles(self) -> None:
        """Before the first cycle of a control loop: the trajectory clock from zero, hold the first state."""
        self._controlling = True
        self._t, self._first = 0.0, True
        self._last_read_s = None
        self._wall0 = self._t_prev = time.monotonic()

    def _cycle(self, state, dt: float, t_read: float) -> np.ndarray:
        """One 1 kHz cycle: ``state`` arrived at ``t_read`` (monotonic), ``dt`` after the previous one on the
        robot's clock; the joint positions to command now (the same for every libfranka API generation)."""
        # the gap on the PC's clock too: after this process was stopped, libfranka may hand out the states
        # queued meanwhile one period apart
        gap, self._t_prev = max(dt, t_read - self._t_prev), t_read
        t = self._t
        lag = (t_read - self._wall0) - (t + dt)
        if lag > CLOCK_MAX_LAG_S:
            self._wall0, lag = t_read - (t + dt), 0.0
        catch_up = min(max(lag - CLOCK_DEADBAND_S, 0.0) * CLOCK_GAIN, CLOCK_MAX_RATE * dt)
        t += dt + catch_up
        self._t = t
        self.clock_catch_up_s += catch_up
        q = self._publish(state)
        self._time_cycle(t_read, dt, float(getattr(state, "control_command_success_rate", 1.0)))
        with self._lock:
            if self._first or self._hold is None:
                self._hold, self._first = q, False
            if self._traj is not None and gap > self.stall_s:  # first: this process itself stalled
                self._stall_stop(q, gap)
            if self._traj is not None and (why := self._watchdog.check()) is not None:
                self._watchdog_stop(q, why)
            if self._traj is not None and self._traj_t0 is None and self._q_cmd is not None:
                if (why := first_step_violation(self._traj.positions[0], self._q_cmd, self.limits)) is not None:
                    self._refuse_start(why)
            if self._traj is not None:
                if self._traj_t0 is None:
                    self._traj_t0 = t
                q_cmd = self._traj.sample(t - self._traj_t0)
            else:
                q_cmd = self._hold
            self._q_cmd = np.asarray(q_cmd, dtype=float)
            return self._q_cmd

    def _time_cycle(self, now: float, robot_period_s: float, success_rate: float) -> None:
        if self._last_read_s is not None:
            gap = now - self._last_read_s
            self._gaps[self.control_periods % LOOP_WINDOW] = gap
            self.max_gap_s = max(self.max_gap_s, gap)
            self.control_periods += 1
        self._last_read_s = now
        missed = round(robot_period_s / CONTROL_PERIOD_S) - 1
        if missed > 0:
            self.late_cycles += 1
            self.missed_cycles += missed
        self.min_success_rate = min(self.min_success_rate, success_rate)

    def loop_stats(self) -> dict[str, float]:
        """The 1 kHz loop so far: periods (wall clock between cycles) p50 / p99 / max in ms over the last
        ``LOOP_WINDOW``, cycles, late cycles (the robot's clock advanced more than one period), missed periods,
        the lowest ``control_command_success_rate``, communication-constraint reflexes."""
        n = min(self.control_periods, LOOP_WINDOW)
        gaps = self._gaps[:n] * 1000.0
        p50, p99 = (float(v) for v in np.percentile(gaps, [50, 99])) if n else (0.0, 0.0)
        return {
            "cycles": float(self.control_periods),
            "period_p50_ms": p50,
            "period_p99_ms": p99,
            "period_max_ms": self.max_gap_s * 1000.0,
            "late_cycles": float(self.late_cycles),
            "missed_cycles": float(self.missed_cycles),
            "min_success_rate": self.min_success_rate,
            "communication_errors": float(sum("communication_constraints" in f for f in self.failures)),
            "clock_catch_up_s": self.clock_catch_up_s,
            "stall_stops": float(self.stall_stops),
        }

    def health_info(self) -> dict[str, str]:
        """:meth:`loop_stats` for the service's health info (``harvest status``), recomputed once a second."""
        now = time.monotonic()
        if now - self._info_at >= 1.0:
            self._info_at = now
            self._info = {f"loop_{k}": f"{v:.3f}".rstrip("0").rstrip(".") for k, v in self.loop_stats().items()}
        return self._info

    def _refuse_start(self, why: str) -> None:
        """Inside the lock: a trajectory whose first step is too large where it starts: hold, fail the motion."""
        self._traj, self._hold = None, self._q_cmd
        err = LimitViolation(f"trajectory refused by the robot side: {why}")
        self._failure, self._failure_motion, self._failure_raised = err, self._motion, False
        self.failures.append(str(err))
        self._lock.notify_all()
        log.error("franka: %s; holding position", err)

    def _stall_stop(self, q: np.ndarray, gap_s: float) -> None:
        """Inside the lock: the loop resumed after a stall; hold the position last commanded (where the robot has
        stood through the stall: the states that arrive first after it can be the queued, older ones), fail."""
        self._traj, self._hold = None, (self._q_cmd if self._q_cmd is not None else q)
        err = NoRobotState(f"control loop stalled for {gap_s * 1000:.0f} ms mid-motion: holding its last command")
        self._failure, self._failure_motion, self._failure_raised = err, self._motion, False
        self.failures.append(str(err))
        self.stall_stops += 1
        self._lock.notify_all()
        log.error("franka: %s", err)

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
        try:  # the state says which reflex; after a network error a read would only wait (GIL held) for nothing
            if not is_network_error(exc):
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
        t_fail = t_ok = time.monotonic()
        while self._running.is_set():
            try:
                self._publish(self.robot.read_once())
                t_ok = time.monotonic()
            except Exception as exc:  # still no connection: the deadman (read_state age) reports it
                log.debug("read_once failed: %s", exc)
                if time.monotonic() - t_ok >= RECONNECT_AFTER_S:
                    self._reconnect()
                    t_ok = time.monotonic()
                time.sleep(READ_RETRY_S)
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

    def _reconnect(self) -> None:
        """After libfranka lost the connection its Robot stays broken: close it and open a new one (states only;
        control restarts holding the measured position after the recovery, no motion resumes)."""
        plf = self._plf
        cfg = plf.RealtimeConfig.kEnforce if self.realtime else plf.RealtimeConfig.kIgnore
        self.robot = None  # closes libfranka's connection first: the Control unit serves one client
        try:
            self.robot = plf.Robot(self.robot_ip, cfg)
            log.info("franka: connection to %s opened again", self.robot_ip)
        except Exception as exc:
            log.warning("franka: reconnect to %s failed: %s", self.robot_ip, exc)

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
        # The robot side enforces the robot model's limits on the whole motion it plays, from the position it is
        # commanded to now (what libfranka's motion generator continues from), whatever the planner believed.
        with self._lock:
            q_now = self._q_cmd if self._q_cmd is not None else (self._latest.q if self._latest is not None else None)
        if q_now is not None:
            trajectory = blend_start(trajectory, q_now)
        if q_now is not None and len(trajectory.times_s) and float(trajectory.times_s[0]) > 0:
            # played from the robot's position at rest to the first sample, as the check reads it
            trajectory = dataclasses.replace(
                trajectory,
                times_s=np.concatenate(([0.0], trajectory.times_s)),
                positions=np.vstack([q_now[None, :], trajectory.positions]),
                velocities=np.vstack([np.zeros((1, len(q_now))), trajectory.velocities]),
                accelerations=np.vstack([np.zeros((1, len(q_now))), trajectory.accelerations]),
            )
        why = trajectory_violation(trajectory, q_now, self.limits)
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
            closing = width_m < self._width  # closing: grasp with force, any width down to width_m
            try:
                if isinstance(self.hand, HandProcess):
                    cmd = (
                        ("grasp", width_m, speed_m_s, force_n, 0.005, self._max_width)
                        if closing
                        else ("move", width_m, speed_m_s)
                    )
                    width, grasped, _, ok = self.hand.call(*cmd)
                    self._width, self._grasped = width, grasped and ok
                    return
                if closing:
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
