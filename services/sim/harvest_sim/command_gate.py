"""The robot side's command gate: what a JointTrajectory or GripperCommand must pass before the simulated robot
plays it, and what the robot does instead when it does not (hold where it is, or nothing), with the reason.

Pure (no Zenoh): :class:`CommandGate` reads and commands the robot through a runtime (``stamp_ns()``,
``time_offset_ns`` and ``scene``: the :class:`~harvest_sim.service.SimRuntime`, or a test's stand-in) and
counts on the stream's :class:`~harvest_core.stats.StreamCounters`. Every command is refused while the
commander is lost, and every command's header is checked the same way (:func:`command_problem`: robot, stamp
ahead of or behind the robot clock); then a trajectory's motion is checked against the Panda's limits from where
the robot is, and a gripper command waits for the robot to stand still.
"""

from __future__ import annotations

import logging
from collections.abc import MutableMapping
from typing import Any, Protocol

import numpy as np

from harvest_core.robot import A_MAX, J_MAX, Q_MAX, Q_MIN, V_MAX
from harvest_core.stats import StreamCounters
from harvest_sim.messages import CommandError, trajectory_from_msg
from harvest_sim.trajectory import command_problem

__all__ = ["CommandGate"]

log = logging.getLogger(__name__)


class Runtime(Protocol):
    time_offset_ns: int
    scene: Any

    def stamp_ns(self) -> int: ...


class CommandGate:
    """``step_s``: the robot side's control period (commands are read once per loop); ``info``: health info
    (``trajectories_started_on_receipt``, ``trajectory_first_step_max_rad``)."""

    def __init__(
        self,
        rt: Runtime,
        robot_id: str,
        clock_tolerance_s: float,
        max_command_delay_s: float,
        step_s: float,
        info: MutableMapping[str, str] | None = None,
    ) -> None:
        self.rt, self.robot_id = rt, robot_id
        self.clock_tolerance_s, self.max_command_delay_s = clock_tolerance_s, max_command_delay_s
        self.step_s = step_s
        self.info: MutableMapping[str, str] = info if info is not None else {}
        self.first_step_max = 0.0

    def _admit(self, counters: StreamCounters, commander_lost: bool) -> bool:
        """Nothing runs while the commander is lost (sent before the loss, or by a commander that has not beaten
        since)."""
        if commander_lost:
            counters.on_dropped("commander_lost")
        return not commander_lost

    def _header_problem(self, header: Any) -> tuple[str, str] | None:
        """(counter reason, detail) why a command with this header must not run now, or None."""
        return command_problem(
            header.robot_id,
            header.stamp_ns,
            self.robot_id,
            self.rt.stamp_ns(),
            self.clock_tolerance_s,
            self.max_command_delay_s,
        )

    # ---- trajectories -------------------------------------------------------------------------------------------
    def trajectory(self, msg: Any, counters: StreamCounters, commander_lost: bool = False) -> None:
        """Check a JointTrajectory whole (its header, then the motion from where the robot is) and play it, or
        say why not (a counter reason and a log line)."""
        if not self._admit(counters, commander_lost):
            return
        try:
            self._take_trajectory(msg, counters)
        except (CommandError, ValueError) as exc:
            counters.on_dropped("bad_trajectory")
            log.warning("trajectory %d rejected: %s", msg.trajectory_id, exc)

    def _hold_here(self, q_now: np.ndarray, counters: StreamCounters, reason: str) -> None:
        self.rt.scene.set_joint_targets(q_now)
        counters.on_dropped(reason)

    def _take_trajectory(self, msg: Any, counters: StreamCounters) -> None:
        """Raises CommandError for a motion outside the limits."""
        rt, step_s = self.rt, self.step_s
        stamp = msg.header.stamp_ns  # the sender's robot-clock start of the trajectory
        traj = trajectory_from_msg(msg)
        refused = self._header_problem(msg.header)
        q_now = rt.scene.joint_state().position_rad
        hold = traj.duration_s <= 0
        if refused is not None and refused[0] != "wrong_robot" and hold:
            # A stop is never refused, but a stale one holds where the robot is: its position is where the robot
            # was (found by the frozen-commander test: a resumed arm's stale hold pulled the robot 0.4 rad back).
            self._hold_here(q_now, counters, "hold_here")
            log.warning("hold %d %s: holding where the robot is", msg.trajectory_id, refused[1])
            return
        if refused is not None:
            counters.on_dropped(refused[0])
            log.warning("trajectory %d refused: %s", msg.trajectory_id, refused[1])
            return
        start_s = (stamp - rt.time_offset_ns) / 1e9 if stamp >= rt.time_offset_ns else None
        now_s = rt.scene.time_s
        elapsed_s = now_s - start_s if start_s is not None and 0.0 <= start_s <= now_s else 0.0
        # The robot side enforces its own limits on the whole motion it plays: the step from where the robot is
        # to the reference on receipt (whatever the first point's time), then the interpolated curve.
        why = traj.limit_violation(Q_MIN, Q_MAX, V_MAX, A_MAX, q_now, j_max=J_MAX, step_s=step_s, elapsed_s=elapsed_s)
        if hold and why is not None:
            # A stop that is not where the robot is: held where the robot is. A moving robot's commander holds
            # its newest state, up to one delivery behind the robot; anything further is no stop of ours.
            age_s = max(0.0, (rt.stamp_ns() - stamp) / 1e9)
            behind = bool(np.all(np.abs(traj.positions[0] - q_now) <= V_MAX * (age_s + step_s)))
            self._hold_here(q_now, counters, "hold_here" if behind else "bad_trajectory")
            log.warning("hold %d refused (%s): holding where the robot is", msg.trajectory_id, why)
            return
        if why is not None and elapsed_s > 0:
            # Delivered late, the stamped start would step the robot along the curve: started on receipt
            # instead when that is within the limits (the first point where the robot is).
            if traj.limit_violation(Q_MIN, Q_MAX, V_MAX, A_MAX, q_now, j_max=J_MAX, step_s=step_s) is None:
                log.info(
                    "trajectory %d started on receipt, %.3f s after its stamp: %s", msg.trajectory_id, elapsed_s, why
                )
                self.info["trajectories_started_on_receipt"] = str(
                    int(self.info.get("trajectories_started_on_receipt", "0")) + 1
                )
                why, start_s, elapsed_s = None, None, 0.0
        if why is not None:
            raise CommandError(f"outside the Panda's limits: {why}")
        step = float(np.max(np.abs(traj.sample(elapsed_s, q_now)[0] - q_now)))
        if step > self.first_step_max:
            self.first_step_max = step
            self.info["trajectory_first_step_max_rad"] = f"{step:.4f}"
        rt.scene.set_trajectory(traj, start_s)
        counters.on_processed()

    # ---- gripper ------------------------------------------------------------------------------------------------
    def gripper(self, msg: Any, counters: StreamCounters, commander_lost: bool = False) -> None:
        """Move the gripper as the GripperCommand says, between motions only, or say why not."""
        if not self._admit(counters, commander_lost):
            return
        refused = self._header_problem(msg.header)
        if refused is None and self.rt.scene.trajectory_running():
            # The commander's own grasp comes after its approach has ended; a close during the motion
            # knocked the fruit off the tree.
            refused = "during_trajectory", "a trajectory is running: the gripper moves only between motions"
        if refused is not None:
            counters.on_dropped(refused[0])
            log.warning("gripper command %d refused: %s", msg.command_id, refused[1])
            return
        try:
            self.rt.scene.set_gripper(msg.width_m, msg.speed_m_s, msg.force_n)
            counters.on_processed()
        except ValueError as exc:
            counters.on_dropped("bad_gripper_command")
            log.warning("gripper command %d rejected: %s", msg.command_id, exc)
