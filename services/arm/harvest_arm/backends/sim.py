"""The simulator over Zenoh: ``JointTrajectory`` on ``joint_trajectory``, ``GripperCommand`` on
``gripper_command``, state from ``JointState`` on ``joint_state`` (stamped with sim time).

The sim interpolates a trajectory in sim time from its receipt and replaces the one in progress; a single
point at t = 0 holds a position (our stop). Trajectories are sent sampled at the control period, so the sim
may run faster or slower than real time: only the deadman uses the local clock.
"""

from __future__ import annotations

import itertools
import logging
import threading
import time
from collections import deque

import numpy as np

from harvest.v1 import joint_pb2
from harvest_arm.backends.base import ArmBackend, RobotState
from harvest_arm.errors import BackendError, NoRobotState
from harvest_arm.joint_stream import SecondPublisherDetector
from harvest_arm.limits import FRANKA
from harvest_arm.planning import SampledTrajectory
from harvest_core import joints


def trajectory_message(
    traj: SampledTrajectory, robot_id: str, stamp_ns: int, seq: int, trajectory_id: int
) -> joint_pb2.JointTrajectory:
    return joints.trajectory_msg(
        traj.times_s,
        traj.positions,
        traj.velocities,
        robot_id,
        stamp_ns,
        seq,
        trajectory_id,
        accelerations=traj.accelerations,
    )


def state_from_message(msg: joint_pb2.JointState) -> RobotState:
    """Arm joints in ``ARM_JOINTS`` order (harvest_core.joints rules); raises ValueError if unreadable."""
    s = joints.parse_joint_state(msg)
    return RobotState(
        s.stamp_ns, s.position_rad, s.velocity_rad_s, s.gripper_width_m, s.gripper_grasped, time.monotonic()
    )


HOLD_SETPOINT_RAD = 0.02  # a robot at rest this close to its last setpoint holds that setpoint on a stop

# The robot clock advances at most this many times faster than the wall clock (an unpaced simulator), plus
# a tolerance: a state stamped further ahead is a forged or broken clock. Accepting it would make every
# real state after it look out of order: the arm would be blind until restarted.
MAX_CLOCK_RATE = 4.0
STAMP_JUMP_TOLERANCE_NS = 500_000_000


def state_order_problem(last: RobotState | None, st: RobotState) -> str | None:
    """Why ``st`` must not replace ``last`` (a counter reason), or None when it may."""
    if last is None:
        return None
    if st.stamp_ns < last.stamp_ns:
        return "out_of_order"
    wall_ns = max(0.0, st.received_monotonic_s - last.received_monotonic_s) * 1e9
    if st.stamp_ns - last.stamp_ns > MAX_CLOCK_RATE * wall_ns + STAMP_JUMP_TOLERANCE_NS:
        return "future_stamp"
    return None


# A robot clock that went back (a restarted simulator, a replay that loops) or jumped ahead (a replay restamped
# to the wall clock after a sim-time session) is followed once this many states over this much wall time agree
# on the new timeline; a single stale, replayed or forged state is still dropped. The run is fed only with
# refused states and cleared by every accepted one, so it cannot confirm while the current source still talks.
RESTART_CONFIRM_STATES = 5
RESTART_CONFIRM_S = 0.3
# Refused states for this long with none taken: the newest taken state is no longer the robot's (read_state
# raises). Five joint-state periods: a forged state among real ones is followed by a good one within one.
SUSPECT_AFTER_S = 0.05


class ClockRestartDetector:
    """Accepts a jump of the robot clock (back or ahead) only when a consistent run of states confirms it."""

    def __init__(self) -> None:
        self._run: list[RobotState] = []

    def clear(self) -> None:
        self._run.clear()

    def confirms(self, st: RobotState) -> bool:
        """Feed a refused state; True once the new timeline is confirmed."""
        if self._run and state_order_problem(self._run[-1], st) is not None:
            self._run.clear()
        self._run.append(st)
        span = self._run[-1].received_monotonic_s - self._run[0].received_monotonic_s
        if len(self._run) >= RESTART_CONFIRM_STATES and span >= RESTART_CONFIRM_S:
            self._run.clear()
            return True
        return False


# A backlog: after this service was frozen or starved, the states of the stall arrive at once. A command planned
# from one of them starts from a state seconds old and carries its stamp, and the robot refuses it as stale.
# After an arrival gap of BACKLOG_GAP_S, states count as a backlog until either
# - the newest BACKLOG_WINDOW_S (wall time at the measured pace) of robot time arrived no faster than
#   BACKLOG_PACE_FACTOR times the pace of the robot clock measured on the live stream before the gap (the
#   simulator's time_scale sets that pace; unmeasured, MAX_CLOCK_RATE bounds it), or
# - the newest state has had no successor for BACKLOG_QUIET_PERIODS live arrival periods: a backlog delivers its
#   states back to back, so the newest state of a quiet stream (a simulator resuming after a pause) is live.
BACKLOG_GAP_S = 0.1
BACKLOG_WINDOW_S = 0.1
BACKLOG_PACE_FACTOR = 2.0
BACKLOG_SLACK_S = 0.002  # arrival jitter: a window delivered in one batch of a few states
BACKLOG_QUIET_PERIODS = 3.0
BACKLOG_QUIET_MIN_S = 0.02
PACE_HISTORY_S = 2.0  # the pace is measured over this much wall time of the live stream
PACE_MIN_SPAN_S = 0.3  # ... and only from at least this much


class BacklogDetector:
    """Tells the live joint-state stream from a backlog delivered at once. Pure: fed (stamp, arrival) pairs."""

    def __init__(self) -> None:
        self._history: deque[tuple[int, float]] = deque()  # accepted states: robot stamp ns, arrival monotonic s
        self.pace: float | None = None  # robot seconds per wall second on the live stream
        self.period_s: float | None = None  # wall seconds between live arrivals
        self.catching_up = False

    def clear(self) -> None:
        """A new timeline (a restarted or jumped robot clock): its first states are live by definition."""
        self._history.clear()
        self.catching_up = False

    def add(self, stamp_ns: int, received_s: float) -> None:
        h = self._history
        if h and received_s - h[-1][1] > BACKLOG_GAP_S:
            if not self.catching_up:
                self._measure()
            self.catching_up = True
            h.clear()
        h.append((stamp_ns, received_s))
        while len(h) > 2 and received_s - h[0][1] > PACE_HISTORY_S:
            h.popleft()
        if self.catching_up:
            if self._on_pace():
                self.catching_up = False
                while len(h) > 1:  # the pace is measured on the live stream only
                    h.popleft()

    def live(self, now_s: float) -> bool:
        """Whether the newest state is the live stream's (at ``now_s``, monotonic seconds)."""
        return not self.catching_up or now_s - self._history[-1][1] > self.quiet_s

    @property
    def quiet_s(self) -> float:
        return max(BACKLOG_QUIET_MIN_S, BACKLOG_QUIET_PERIODS * (self.period_s or 0.0))

    def _measure(self) -> None:
        (s0, t0), (s1, t1) = self._history[0], self._history[-1]
        if t1 - t0 >= PACE_MIN_SPAN_S and s1 > s0:
            self.pace = (s1 - s0) / 1e9 / (t1 - t0)
            self.period_s = (t1 - t0) / (len(self._history) - 1)

    def _on_pace(self) -> bool:
        """Whether the newest window of robot time arrived on pace."""
        newest_ns, newest_s = self._history[-1]
        pace = self.pace or MAX_CLOCK_RATE
        window_ns = BACKLOG_WINDOW_S * pace * 1e9
        for stamp_ns, received_s in reversed(self._history):
            span_ns = newest_ns - stamp_ns
            if span_ns >= window_ns:
                return span_ns / 1e9 <= BACKLOG_PACE_FACTOR * pace * (newest_s - received_s + BACKLOG_SLACK_S)
        return False


class ZenohSimBackend(ArmBackend):
    """Needs a ``harvest_core.service.ServiceNode`` (publishers/subscribers on the robot's keys)."""

    name = "sim"

    def __init__(self, node) -> None:
        self.node = node
        self._cond = threading.Condition()
        self._latest: RobotState | None = None
        self._seq = itertools.count()
        self._gseq = itertools.count()
        self._traj_ids = itertools.count(1)
        self._traj_pub = self._grip_pub = self._sub = None
        self.rejected_states = 0
        self._restart = ClockRestartDetector()
        self._backlog = BacklogDetector()
        self.backlog_waits = 0  # commands that waited for the live stream after a backlog
        self._refused_since_s: float | None = None  # monotonic arrival of the first state refused since the last taken
        self.arrival_gap_max_s = 0.0  # worst wall gap between two accepted states: what the deadman would see
        self.second_publisher = SecondPublisherDetector(FRANKA.v_max)
        self._setpoint: tuple[np.ndarray, int] | None = None  # the last position commanded, and when it is due

    def connect(self) -> None:
        self._traj_pub = self.node.publisher("joint_trajectory")
        self._grip_pub = self.node.publisher("gripper_command")
        self._sub = self.node.subscriber("joint_state", on_message=self._on_state)

    def disconnect(self) -> None:
        if self._traj_pub is not None and self._latest is not None:
            self.stop()

    def _on_state(self, item) -> None:
        try:
            st = state_from_message(item.message)
        except ValueError as exc:
            self.rejected_states += 1
            self.node.counters_for(item.key).on_dropped("bad_joint_state")
            if self.rejected_states <= 5:
                logging.getLogger(__name__).warning("dropped joint state: %s", exc)
            return
        with self._cond:
            reason = state_order_problem(self._latest, st)
            # A consistent run on another timeline is followed once confirmed: behind (a restarted simulator, a
            # looping replay) or ahead (this service was frozen or cut off, and the stream went on without it).
            if reason is not None and self._restart.confirms(st):
                jump_s = (st.stamp_ns - self._latest.stamp_ns) / 1e9 if self._latest is not None else 0.0
                logging.getLogger(__name__).warning("robot clock jumped %+.3f s: following it", jump_s)
                # counted: the state itself is taken
                self.node.counters_for(item.key).on_dropped("clock_restart" if jump_s < 0 else "clock_jump")
                self._backlog.clear()
                reason = None
            elif reason is None:
                self._restart.clear()
            if reason is not None:
                self.node.counters_for(item.key).on_dropped(reason)
                if reason == "out_of_order":
                    self._inconsistent(item.key, st.received_monotonic_s, "a state stamped before the newest")
                if self._refused_since_s is None:
                    self._refused_since_s = st.received_monotonic_s
                return
            if self._latest is not None and (
                jump := SecondPublisherDetector.jump_problem(
                    self._latest.q, self._latest.stamp_ns, st.q, st.stamp_ns, self.second_publisher.v_max
                )
            ):
                self.node.counters_for(item.key).on_dropped("inconsistent_state")  # counted; the state is taken
                self._inconsistent(item.key, st.received_monotonic_s, jump)
            if self._latest is not None:
                gap_s = st.received_monotonic_s - self._latest.received_monotonic_s
                if gap_s > self.arrival_gap_max_s:
                    self.arrival_gap_max_s = gap_s
                    info = getattr(self.node, "info", None)  # the service's health info (not on test doubles)
                    if info is not None:
                        info["joint_state_arrival_gap_max_ms"] = f"{1e3 * gap_s:.1f}"
            self._latest = st
            self._refused_since_s = None
            self._backlog.add(st.stamp_ns, st.received_monotonic_s)
            self._cond.notify_all()

    def _inconsistent(self, key: str, now_s: float, why: str) -> None:
        before = self.second_publisher.trips
        self.second_publisher.event(now_s, why)
        if self.second_publisher.trips > before:
            logging.getLogger(__name__).error("%s", self.second_publisher.reason)
            info = getattr(self.node, "info", None)
            if info is not None:
                info["joint_state_second_publisher"] = str(self.second_publisher.trips)

    def _suspect(self) -> str | None:
        """Why the newest accepted state cannot be trusted although it arrived recently: every state since has
        been refused for a while (after a freeze this service took a backlog of old states, then the live
        stream looks like a jump ahead). One forged state among real ones never makes it suspect."""
        since = self._refused_since_s
        if since is not None and time.monotonic() - since > SUSPECT_AFTER_S:
            return f"every joint state for {time.monotonic() - since:.3f} s disagrees with the last one accepted"
        return None

    def read_state(self, max_age_s: float | None = None) -> RobotState:
        with self._cond:
            st = self._latest
        if st is None:
            raise NoRobotState("no joint state received from the simulator")
        if (why := self._suspect()) is not None:
            raise NoRobotState(why)
        if (why := self.second_publisher.fault(time.monotonic())) is not None:
            raise NoRobotState(why)
        if max_age_s is not None and time.monotonic() - st.received_monotonic_s > max_age_s:
            raise NoRobotState(
                f"last joint state arrived {time.monotonic() - st.received_monotonic_s:.3f} s ago "
                f"(deadman {max_age_s:.3f} s)"
            )
        return st

    def wait_state(self, newer_than_ns: int, timeout_s: float) -> RobotState:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._latest is None or self._latest.stamp_ns <= newer_than_ns:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise NoRobotState(f"no fresh joint state within {timeout_s * 1000:.0f} ms (deadman)")
                self._cond.wait(left)
            latest = self._latest
        if (why := self.second_publisher.fault(time.monotonic())) is not None:
            raise NoRobotState(why)  # during a motion: the primitive halts
        return latest

    def wait_live(self, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            if not self._backlog.live(time.monotonic()):
                self.backlog_waits += 1
                info = getattr(self.node, "info", None)  # the service's health info (not on test doubles)
                if info is not None:
                    info["joint_state_backlog_waits"] = str(self.backlog_waits)
                logging.getLogger(__name__).info("joint states arrive as a backlog: waiting for the live stream")
            while not self._backlog.live(time.monotonic()):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(min(left, self._backlog.quiet_s))  # wake to see whether the stream went quiet
            return True

    def _stamp(self) -> int:
        return self._latest.stamp_ns if self._latest is not None else 0

    def send_trajectory(self, trajectory: SampledTrajectory) -> None:
        if self._traj_pub is None:
            raise BackendError("sim backend not connected")
        stamp = self._stamp()
        self._traj_pub.put(
            trajectory_message(trajectory, self.node.robot, stamp, next(self._seq), next(self._traj_ids))
        )
        self._setpoint = (np.array(trajectory.positions[-1], dtype=float), stamp + int(trajectory.times_s[-1] * 1e9))

    def stop(self, q_hold: np.ndarray | None = None) -> None:
        if self._traj_pub is None:
            return
        q = q_hold if q_hold is not None else self._hold_point()
        if q is None:
            return
        self._traj_pub.put(joints.hold_msg(q, self.node.robot, self._stamp(), next(self._seq), next(self._traj_ids)))
        self._setpoint = (np.array(q, dtype=float), self._stamp())

    def _hold_point(self) -> np.ndarray | None:
        """Where to hold: the measured position, or, at rest near it, the last setpoint (its trajectory over).
        Holding the measured position of a robot at rest lowers its setpoint by the servos' sag under gravity,
        a few mrad at each stop: repeated e-stops walked an idle robot 19 mrad down."""
        latest = self._latest
        if latest is None:
            return None
        if self._setpoint is not None:
            q, end_ns = self._setpoint
            if latest.stamp_ns >= end_ns and float(np.max(np.abs(q - latest.q))) < HOLD_SETPOINT_RAD:
                return q
        return latest.q

    def gripper(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        if self._grip_pub is None:
            raise BackendError("sim backend not connected")
        msg = joint_pb2.GripperCommand(
            width_m=width_m, speed_m_s=speed_m_s, force_n=force_n, command_id=next(self._gseq)
        )
        msg.header.stamp_ns, msg.header.robot_id = self._stamp(), self.node.robot
        self._grip_pub.put(msg)
