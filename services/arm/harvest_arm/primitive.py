"""The paper's harvesting primitive (Fig. 6b) as a state machine over an :class:`ArmBackend`.

    home -> pre_grasp -> approach -> grasp -> retreat -> transport -> release -> home

- pre_grasp: joint move to the waypoint ``pre_grasp_margin_m`` back along the approach axis from the target.
- approach: straight TCP line to the target plus ``approach_offset_m`` (+2 cm) along the approach axis.
- grasp: close the gripper; the fingers must stop on the fruit (``gripper_grasped``), not on each other.
- retreat: straight line back along the approach axis (pulls the fruit off its fixture).
- transport / release / home: joint move above the basket, open, dwell, joint move home.

Every motion is planned (and its whole path checked: joint limits, workspace box) before it is sent; the
target is checked for workspace and reachability (pre-grasp, line, basket) before the arm moves at all.
Execution is monitored on every robot state: e-stop latch, STOP requests, deadman (no fresh state), tracking
error, and a robot-clock timeout. Any failure halts the robot and raises an :class:`ArmError` whose
``failure`` is the ``harvest.v1.FailureReason``. Time is the robot clock (state stamps) throughout.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from harvest_arm.backends.base import ArmBackend, RobotState
from harvest_arm.config import ArmConfig
from harvest_arm.errors import (
    Aborted,
    ArmError,
    EStopped,
    GripperError,
    IKError,
    MotionTimeout,
    NoRobotState,
    PlanningError,
)
from harvest_arm.kinematics import PandaKinematics, rpy_matrix
from harvest_arm.limits import JointLimits
from harvest_arm.planning import CartesianLimits, SampledTrajectory, plan_cartesian_line, plan_joint_move
from harvest_arm.safety import EStopLatch, WorkspaceBox

log = logging.getLogger(__name__)

# How long a command at rest waits for the live joint-state stream after a backlog (harvest_arm.backends.sim):
# a backlog drains in milliseconds, and the live pace is confirmed over 0.1 s of robot time.
BACKLOG_WAIT_S = 1.0
PICK_STEPS = ("home", "pre_grasp", "approach", "grasp", "retreat", "transport", "release", "return_home")


@dataclass
class StepRecord:
    step: str
    duration_s: float = 0.0  # robot clock
    planning_ms: float = 0.0  # wall clock


@dataclass
class StepEvent:
    """Reported to the observer when a step finishes (``ok``) or fails."""

    step: str
    ok: bool
    record: StepRecord
    detail: str = ""


@dataclass
class PickPlan:
    target_m: np.ndarray
    pre_grasp_m: np.ndarray
    grasp_m: np.ndarray
    retreat_m: np.ndarray
    q_pre_grasp: np.ndarray
    approach: SampledTrajectory
    q_basket: np.ndarray
    planning_ms: float


@dataclass
class PickReport:
    steps: list[StepRecord] = field(default_factory=list)
    plan: PickPlan | None = None

    @property
    def cycle_time_s(self) -> float:
        return sum(s.duration_s for s in self.steps)

    @property
    def planning_ms(self) -> float:
        return sum(s.planning_ms for s in self.steps) + (self.plan.planning_ms if self.plan else 0.0)


class HarvestPrimitive:
    """Plans and executes picks on one backend. Not re-entrant: one motion at a time (the service
    serialises commands); :meth:`request_stop` and the e-stop latch may be used from other threads."""

    def __init__(
        self,
        cfg: ArmConfig,
        backend: ArmBackend,
        kinematics: PandaKinematics | None = None,
        estop: EStopLatch | None = None,
        serial_gripper=None,
        on_step: Callable[[StepEvent], None] | None = None,
    ) -> None:
        self.cfg = cfg
        self.backend = backend
        self.hard_limits: JointLimits = JointLimits.for_model(cfg.model)
        self.limits = self.hard_limits.scaled(
            cfg.velocity_fraction, cfg.acceleration_fraction, cfg.jerk_fraction, cfg.position_margin_rad
        )
        self.kin = kinematics or PandaKinematics(self.hard_limits, position_margin_rad=cfg.position_margin_rad)
        self.rotation = rpy_matrix(*cfg.tcp_rpy_rad)
        self.approach_axis = self.rotation[:, 2]
        self.workspace = WorkspaceBox.from_bounds(cfg.workspace_min_m, cfg.workspace_max_m)
        self.cartesian = CartesianLimits(
            cfg.cartesian_velocity_m_s, cfg.cartesian_acceleration_m_s2, cfg.cartesian_jerk_m_s3
        )
        self.estop = estop or EStopLatch()
        self.serial_gripper = serial_gripper
        self.on_step = on_step
        # Called right before every trajectory and gripper command leaves: the service beats its heartbeat
        # there, so that the robot side, whose watchdog refuses commands until the commander beats again, has a
        # fresh beat ahead of the command (after a freeze the loop's own beat may come after the command).
        self.before_command: Callable[[], object] | None = None
        self._stop_request = threading.Event()
        self.dt = cfg.control_period_s
        self.deadman_s = cfg.deadman_ms / 1000.0
        self.step = "idle"
        self._monitoring_since_s: float | None = None  # monotonic start of the trajectory being monitored
        self._monitored_s = 0.0  # monotonic time the monitor last handled a state
        self.home_q = self._solve_home()

    # --- set-up -------------------------------------------------------------------------------------------
    def _solve_home(self) -> np.ndarray:
        if self.cfg.home_q_rad:
            q = np.array(self.cfg.home_q_rad)
            self.workspace.check(self.kin.tcp_position(q), "home TCP")
            return q
        self.workspace.check(self.cfg.home_tcp_m, "home_tcp_m")
        try:
            return self.kin.ik(self.cfg.home_tcp_m, self.rotation, self.cfg.home_seed_rad, restarts=0).q
        except IKError as exc:
            raise ArmError(f"home_tcp_m: {exc}") from exc

    # --- commands from other threads ----------------------------------------------------------------------
    def request_stop(self) -> None:
        """Halt the motion in progress at the next robot state (FAILURE_ABORTED)."""
        self._stop_request.set()

    # --- planning -----------------------------------------------------------------------------------------
    def plan_pick(self, target_m, q_start: np.ndarray | None = None) -> PickPlan:
        """Check and plan everything a pick needs before the arm moves. Raises WorkspaceViolation,
        UnreachableError, IKError or PlanningError saying which waypoint failed."""
        t_wall = time.perf_counter()
        target = np.asarray(target_m, dtype=float).reshape(3)
        self.workspace.check(target, "target")
        a = self.approach_axis
        pre = target - self.cfg.pre_grasp_margin_m * a
        grasp = target + self.cfg.approach_offset_m * a
        retreat = grasp - self.cfg.retreat_m * a
        for p, what in (
            (pre, "pre-grasp waypoint"),
            (grasp, "grasp point"),
            (retreat, "retreat point"),
            (self.cfg.basket_drop_m, "basket_drop_m"),
        ):
            self.workspace.check(p, what)
        seed = self.home_q if q_start is None else q_start
        # The grasp point first (the most demanding pose), then the pre-grasp waypoint seeded from it so the
        # line between them stays on one IK branch; fall back to other pre-grasp solutions.
        q_grasp = self.kin.ik(grasp, self.rotation, seed).q
        candidates = [q_grasp, seed]
        errors = []
        for c in candidates:
            try:
                q_pre = self.kin.ik(pre, self.rotation, c, restarts=0 if c is q_grasp else 30).q
                approach = plan_cartesian_line(
                    self.kin, q_pre, grasp, self.rotation, self.limits, self.dt, self.cartesian, label="approach"
                )
                break
            except (IKError, PlanningError) as exc:
                errors.append(str(exc))
        else:
            raise IKError(f"no straight approach from the pre-grasp waypoint: {'; '.join(errors)}")
        self._check_path(approach)
        q_basket = self.kin.ik(self.cfg.basket_drop_m, self.rotation, approach.goal).q
        return PickPlan(target, pre, grasp, retreat, q_pre, approach, q_basket, (time.perf_counter() - t_wall) * 1e3)

    def _check_path(self, traj: SampledTrajectory) -> None:
        """Hard limits on every sample; the TCP of every sample inside the workspace box."""
        traj.check(self.hard_limits)
        stride = max(1, len(traj) // 200)
        idx = list(range(0, len(traj), stride)) + [len(traj) - 1]
        for i in idx:
            self.workspace.check(
                self.kin.tcp_position(traj.positions[i]),
                f"{traj.label or 'trajectory'} TCP at t={traj.times_s[i]:.2f} s",
            )

    def _joint_move(self, q_goal, label: str, state: RobotState) -> SampledTrajectory:
        traj = plan_joint_move(state.q, q_goal, self.limits, self.dt, label=label)
        self._check_path(traj)
        return traj

    # --- execution ----------------------------------------------------------------------------------------
    def halt(self) -> None:
        """Stop the robot where it is now; a failing backend stop is logged, never raised."""
        self._halt()

    def _halt(self) -> None:
        try:
            self.backend.stop()
        except Exception:  # the halt must not mask the reason we are halting
            log.exception("backend stop failed")

    def _check_interrupts(self) -> None:
        if self.estop.active:
            self._halt()
            raise EStopped(f"e-stop: {self.estop.reason}")
        if self._stop_request.is_set():
            self._stop_request.clear()
            self._halt()
            raise Aborted("stopped on request")

    def _next_state(self, last_ns: int) -> RobotState:
        try:
            st = self.backend.wait_state(last_ns, self.deadman_s)
        except NoRobotState:
            self._halt()
            raise
        self._monitored_s = time.monotonic()
        return st

    def monitor_stall_s(self) -> float:
        """How long the monitor of the trajectory in progress has gone without handling a state (0 when no
        trajectory is being monitored). The service stops its heartbeat while this exceeds the deadman: the
        robot would otherwise play on under a stuck monitor."""
        since = self._monitoring_since_s
        if since is None:
            return 0.0
        return time.monotonic() - max(since, self._monitored_s)

    def current_state(self) -> RobotState:
        """The state a command is planned from and stamped with, at rest: never one of a backlog (the states of
        a stall of this service, delivered at once), which the robot would refuse as stale."""
        try:
            if not self.backend.wait_live(BACKLOG_WAIT_S):
                raise NoRobotState(f"joint states still arrive as a backlog after {BACKLOG_WAIT_S:.1f} s of waiting")
            return self.backend.read_state(max_age_s=self.deadman_s)
        except NoRobotState:
            self._halt()
            raise

    def start_state(self) -> RobotState:
        """The state a command starts from, at rest: when the newest one is older than the deadman (the robot
        side paused, e.g. the simulator building a new scene), wait up to one deadman for a fresh one before
        failing. Nothing moves meanwhile; during a motion the deadman itself applies (:meth:`current_state`)."""
        try:
            return self.backend.read_state(max_age_s=self.deadman_s)
        except NoRobotState as first:
            try:
                stale = self.backend.read_state()  # of any age: the one a fresh state must follow
            except NoRobotState:
                raise first from None
            try:
                self.backend.wait_state(stale.stamp_ns, self.deadman_s)
            except NoRobotState:
                raise first from None
            return self.current_state()

    def execute(self, traj: SampledTrajectory) -> float:
        """Send ``traj`` and monitor it to its end; returns its robot-clock duration (s)."""
        self._check_interrupts()
        self._check_path(traj)
        start = self.current_state()
        self._monitoring_since_s = time.monotonic()
        try:
            if self.before_command is not None:
                self.before_command()
            self.backend.send_trajectory(traj)
            return self._monitor(traj, start)
        finally:
            self._monitoring_since_s = None

    def _monitor(self, traj: SampledTrajectory, start: RobotState) -> float:
        t0, last = start.stamp_ns, start.stamp_ns
        deadline = traj.duration_s + self.cfg.settle_timeout_s
        while True:
            st = self._next_state(last)
            last = st.stamp_ns
            self._check_interrupts()
            elapsed = (st.stamp_ns - t0) / 1e9
            # The robot starts on receipt, up to a period after t0: compare with the reference a period back.
            ref = traj.sample(elapsed - self.dt)
            err = float(np.max(np.abs(st.q - ref)))
            if err > self.cfg.max_tracking_error_rad and elapsed < traj.duration_s:
                self._halt()
                raise Aborted(f"{traj.label}: tracking error {err:.3f} rad at t={elapsed:.2f} s (collision or stall?)")
            if elapsed >= traj.duration_s and float(np.max(np.abs(st.q - traj.goal))) < self.cfg.goal_tolerance_rad:
                return elapsed
            if elapsed > deadline:
                self._halt()
                raise MotionTimeout(
                    f"{traj.label}: goal not reached {self.cfg.settle_timeout_s:.1f} s after the "
                    f"trajectory end (error {float(np.max(np.abs(st.q - traj.goal))):.3f} rad)"
                )

    def grip(self, width_m: float, label: str, expect_object: bool) -> float:
        """Move the fingers to ``width_m``; returns the robot-clock duration. With ``expect_object`` the fingers
        must stop on an object wider than ``min_grasp_width_m``."""
        self._check_interrupts()
        start = self.current_state()
        cfg = self.cfg
        if self.serial_gripper is not None:
            self.serial_gripper.start_move(width_m, cfg.gripper_speed_m_s, cfg.grasp_force_n)
        else:
            if self.before_command is not None:
                self.before_command()
            self.backend.gripper(width_m, cfg.gripper_speed_m_s, cfg.grasp_force_n)
        t0, last = start.stamp_ns, start.stamp_ns
        hist: list[tuple[float, float]] = []
        while True:
            st = self._next_state(last)
            last = st.stamp_ns
            self._check_interrupts()
            elapsed = (st.stamp_ns - t0) / 1e9
            width, grasped = st.gripper_width_m, st.gripper_grasped
            done = False
            if self.serial_gripper is not None:
                reply = self.serial_gripper.poll()
                if reply is not None:
                    width, grasped, done = reply.width_m, reply.grasped, True
            else:
                hist.append((elapsed, width))
                while hist and hist[0][0] < elapsed - 0.1:
                    hist.pop(0)
                settled = elapsed > 0.15 and max(w for _, w in hist) - min(w for _, w in hist) < 2e-4
                done = not st.gripper_busy and (abs(width - width_m) < 1e-3 or settled)
            if done:
                if expect_object and (not grasped or width < cfg.min_grasp_width_m):
                    raise GripperError(
                        f"{label}: fingers closed to {width * 1000:.1f} mm without holding the "
                        f"fruit (grasped={grasped})"
                    )
                return elapsed
            if elapsed > cfg.gripper_timeout_s:
                raise GripperError(
                    f"{label}: gripper did not finish within {cfg.gripper_timeout_s:.1f} s "
                    f"(width {width * 1000:.1f} mm)"
                )

    def dwell(self, seconds: float) -> float:
        """Wait ``seconds`` of robot time, still monitoring the e-stop and the deadman."""
        start = self.current_state()
        last = start.stamp_ns
        while True:
            st = self._next_state(last)
            last = st.stamp_ns
            self._check_interrupts()
            if (st.stamp_ns - start.stamp_ns) / 1e9 >= seconds:
                return (st.stamp_ns - start.stamp_ns) / 1e9

    # --- steps --------------------------------------------------------------------------------------------
    def _run_step(self, report: PickReport, step: str, fn: Callable[[StepRecord], float]) -> None:
        self.step = step
        rec = StepRecord(step)
        try:
            rec.duration_s = fn(rec)
        except ArmError as exc:
            report.steps.append(rec)
            if self.on_step:
                self.on_step(StepEvent(step, False, rec, str(exc)))
            raise
        report.steps.append(rec)
        if self.on_step:
            self.on_step(StepEvent(step, True, rec))

    def _move_step(self, rec: StepRecord, q_goal, label: str) -> float:
        traj = self._joint_move(q_goal, label, self.current_state())
        rec.planning_ms += traj.planning_ms
        return self.execute(traj)

    def _line_step(self, rec: StepRecord, p_goal, label: str) -> float:
        traj = plan_cartesian_line(
            self.kin, self.current_state().q, p_goal, self.rotation, self.limits, self.dt, self.cartesian, label=label
        )
        rec.planning_ms += traj.planning_ms
        return self.execute(traj)

    def go_home(self, report: PickReport | None = None, step: str = "home") -> PickReport:
        report = report or PickReport()

        def home(rec: StepRecord) -> float:
            d = self.grip(self.cfg.gripper_open_m, "open gripper", expect_object=False)
            if float(np.max(np.abs(self.current_state().q - self.home_q))) < self.cfg.goal_tolerance_rad:
                return d
            return d + self._move_step(rec, self.home_q, step)

        self._run_step(report, step, home)
        return report

    def move_joints(self, q_goal) -> PickReport:
        report = PickReport()
        q_goal = np.asarray(q_goal, dtype=float)
        self._run_step(report, "move_joints", lambda rec: self._move_step(rec, q_goal, "move_joints"))
        return report

    def pick(self, target_m, report: PickReport | None = None) -> PickReport:
        """The full primitive for a fruit at ``target_m`` (base frame). Raises ArmError on failure (the robot
        is halted; the partial ``report`` holds the steps done)."""
        report = report or PickReport()
        self._stop_request.clear()
        self._check_interrupts()
        plan = self.plan_pick(target_m)
        report.plan = plan
        self.go_home(report)
        self._run_step(report, "pre_grasp", lambda rec: self._move_step(rec, plan.q_pre_grasp, "pre_grasp"))

        def approach(rec: StepRecord) -> float:
            rec.planning_ms += plan.approach.planning_ms
            return self.execute(plan.approach)

        self._run_step(report, "approach", approach)
        try:
            self._run_step(report, "grasp", lambda rec: self.grip(self.cfg.gripper_close_m, "grasp", True))
        except GripperError:
            self._recover(plan)
            raise
        self._run_step(report, "retreat", lambda rec: self._line_step(rec, plan.retreat_m, "retreat"))
        self._run_step(report, "transport", lambda rec: self._move_step(rec, plan.q_basket, "transport"))

        def release(rec: StepRecord) -> float:
            return self.grip(self.cfg.gripper_open_m, "release", False) + self.dwell(self.cfg.release_dwell_s)

        self._run_step(report, "release", release)
        self.go_home(report, step="return_home")
        self.step = "idle"
        return report

    def _recover(self, plan: PickPlan) -> None:
        """After a missed grasp: open, back out along the approach axis, go home (best effort)."""
        try:
            self.grip(self.cfg.gripper_open_m, "recover: open", False)
            rec = StepRecord("recover")
            self._line_step(rec, plan.retreat_m, "recover: retreat")
            self._move_step(rec, self.home_q, "recover: home")
        except ArmError as exc:
            log.warning("recovery after a missed grasp failed: %s", exc)
