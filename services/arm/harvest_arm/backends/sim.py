"""The simulator over Zenoh: ``JointTrajectory`` on ``joint_trajectory``, ``GripperCommand`` on
``gripper_command``, state from ``JointState`` on ``joint_state`` (stamped with sim time).

The sim interpolates a trajectory in sim time from its receipt and replaces the one in progress; a single
point at t = 0 holds a position (our stop). Trajectories are sent sampled at the control period, so the sim
may run faster or slower than real time: only the deadman uses the local clock.
"""

from __future__ import annotations

import itertools
import threading
import time

import numpy as np

from harvest.v1 import joint_pb2
from harvest_arm.backends.base import ArmBackend, RobotState
from harvest_arm.errors import BackendError, NoRobotState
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
        self._refused_since_s: float | None = None  # monotonic arrival of the first state refused since the last taken
        self.arrival_gap_max_s = 0.0  # worst wall gap between two accepted states: what the deadman would see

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
                import logging

                logging.getLogger(__name__).warning("dropped joint state: %s", exc)
            return
        with self._cond:
            reason = state_order_problem(self._latest, st)
            # A consistent run on another timeline is followed once confirmed: behind (a restarted simulator, a
            # looping replay) or ahead (this service was frozen or cut off, and the stream went on without it).
            if reason is not None and self._restart.confirms(st):
                import logging

                jump_s = (st.stamp_ns - self._latest.stamp_ns) / 1e9 if self._latest is not None else 0.0
                logging.getLogger(__name__).warning("robot clock jumped %+.3f s: following it", jump_s)
                # counted: the state itself is taken
                self.node.counters_for(item.key).on_dropped("clock_restart" if jump_s < 0 else "clock_jump")
                reason = None
            elif reason is None:
                self._restart.clear()
            if reason is not None:
                self.node.counters_for(item.key).on_dropped(reason)
                if self._refused_since_s is None:
                    self._refused_since_s = st.received_monotonic_s
                return
            if self._latest is not None:
                gap_s = st.received_monotonic_s - self._latest.received_monotonic_s
                if gap_s > self.arrival_gap_max_s:
                    self.arrival_gap_max_s = gap_s
                    info = getattr(self.node, "info", None)  # the service's health info (not on test doubles)
                    if info is not None:
                        info["joint_state_arrival_gap_max_ms"] = f"{1e3 * gap_s:.1f}"
            self._latest = st
            self._refused_since_s = None
            self._cond.notify_all()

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
            return self._latest

    def _stamp(self) -> int:
        return self._latest.stamp_ns if self._latest is not None else 0

    def send_trajectory(self, trajectory: SampledTrajectory) -> None:
        if self._traj_pub is None:
            raise BackendError("sim backend not connected")
        self._traj_pub.put(
            trajectory_message(trajectory, self.node.robot, self._stamp(), next(self._seq), next(self._traj_ids))
        )

    def stop(self, q_hold: np.ndarray | None = None) -> None:
        if self._traj_pub is None:
            return
        q = q_hold if q_hold is not None else (self._latest.q if self._latest is not None else None)
        if q is None:
            return
        self._traj_pub.put(joints.hold_msg(q, self.node.robot, self._stamp(), next(self._seq), next(self._traj_ids)))

    def gripper(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        if self._grip_pub is None:
            raise BackendError("sim backend not connected")
        msg = joint_pb2.GripperCommand(
            width_m=width_m, speed_m_s=speed_m_s, force_n=force_n, command_id=next(self._gseq)
        )
        msg.header.stamp_ns, msg.header.robot_id = self._stamp(), self.node.robot
        self._grip_pub.put(msg)
