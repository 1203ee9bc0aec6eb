"""The simulator as a mirror of an external robot (``robot = "external"``): the scene's arm follows the joint
states another robot publishes (the ``franka`` backend's ``arm/joint_state``, read from a libfranka-protocol
robot: franky-sim, or a real FR3) kinematically; the tree, the fruit and the wrist camera stay in this scene.

No Zenoh here (the service hands in parsed joint states): :class:`JointStateFollower` takes a state or says why
not (a drop reason for the counters), keeps the newest, and tells a fresh pose from a stale one. A stale pose is
held but not rendered: a frame stamped with an old state would claim the camera stood there *now*.
:func:`place_robot` puts the scene's arm and fingers where the followed state says, with no physics control of
the arm (the servos are pointed at the same position so they do not pull between placements).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harvest_core.robot import N_JOINTS, Q_MAX, Q_MIN
from harvest_sim.robot import FINGER_MAX_M

# A state outside the followed robot's joint ranges by more than this is refused (a forged or corrupt message;
# the robot itself stops at its ranges).
RANGE_TOLERANCE_RAD = 0.01
MAX_GRIPPER_WIDTH_M = 0.2  # wider is no gripper state


@dataclass(frozen=True)
class ExternalPose:
    """Where the external robot was at ``stamp_ns`` (its clock), received at ``received_s`` (local monotonic)."""

    stamp_ns: int
    q: np.ndarray  # (7,) rad, panda_joint1..7
    gripper_width_m: float
    received_s: float


class JointStateFollower:
    """The newest valid joint state of the external robot ``robot_id``, within ``q_min`` / ``q_max``, and
    whether it is fresh (received less than ``stale_s`` ago)."""

    def __init__(self, robot_id: str, q_min, q_max, stale_s: float = 0.25) -> None:
        if not stale_s > 0:
            raise ValueError(f"stale_s must be > 0, got {stale_s}")
        self.robot_id = robot_id
        self.q_min = np.asarray(q_min, dtype=float) - RANGE_TOLERANCE_RAD
        self.q_max = np.asarray(q_max, dtype=float) + RANGE_TOLERANCE_RAD
        self.stale_s = stale_s
        self.latest: ExternalPose | None = None
        self.accepted = 0
        self.stale_spells = 0  # times the stream went silent for stale_s
        self._was_fresh = False

    def offer(
        self, robot_id: str, stamp_ns: int, q, gripper_width_m: float, received_s: float
    ) -> tuple[str, str] | None:
        """Take this state (None), or (drop reason, why) and keep the previous one."""
        if robot_id != self.robot_id:
            return "wrong_robot", f"a state of robot {robot_id!r}, following {self.robot_id!r}"
        q = np.asarray(q, dtype=float)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            return "bad_joint_state", f"positions {q.tolist()} are not {N_JOINTS} finite values"
        if not (math.isfinite(gripper_width_m) and 0.0 <= gripper_width_m <= MAX_GRIPPER_WIDTH_M):
            return "bad_joint_state", f"gripper width {gripper_width_m} m"
        out = np.nonzero((q < self.q_min) | (q > self.q_max))[0]
        if len(out):
            j = int(out[0])
            return "outside_limits", f"joint {j + 1} at {q[j]:.4f} rad, outside the followed robot's range"
        if stamp_ns <= 0:
            return "unstamped", "a state without a stamp"
        if self.latest is not None and stamp_ns <= self.latest.stamp_ns:
            return "out_of_order", f"stamp {stamp_ns} not after the state in hand ({self.latest.stamp_ns})"
        self.latest = ExternalPose(int(stamp_ns), q.copy(), float(gripper_width_m), float(received_s))
        self.accepted += 1
        return None

    def age_s(self, now_s: float) -> float | None:
        """Seconds since the newest state arrived (None: none yet)."""
        return None if self.latest is None else now_s - self.latest.received_s

    def fresh(self, now_s: float) -> ExternalPose | None:
        """The newest state if it arrived less than ``stale_s`` ago, else None."""
        age = self.age_s(now_s)
        ok = age is not None and age < self.stale_s
        if self._was_fresh and not ok:
            self.stale_spells += 1
        self._was_fresh = ok
        return self.latest if ok else None

    def problem(self, now_s: float) -> str | None:
        """Why the mirror is not live, in words (None: it is)."""
        age = self.age_s(now_s)
        if age is None:
            return f"external robot: no joint state from {self.robot_id!r} yet (arm/joint_state)"
        if age >= self.stale_s:
            return f"external robot: its last joint state is {age:.2f} s old (stale after {self.stale_s:g} s)"
        return None


def place_robot(scene, pose: ExternalPose) -> None:
    """Put ``scene``'s arm and fingers at ``pose`` (kinematically: positions set, velocities zero, the model's
    derived quantities recomputed), the servos pointed at the same place (within the scene model's ranges)."""
    import mujoco

    scene.set_joint_targets(np.clip(pose.q, Q_MIN, Q_MAX))
    width = float(np.clip(pose.gripper_width_m, 0.0, 2 * FINGER_MAX_M))
    scene.set_gripper(width, 0.5)
    d = scene.data
    d.qpos[scene._arm_qadr] = pose.q
    d.qvel[scene._arm_dadr] = 0.0
    d.qpos[scene._finger_qadr] = width / 2.0
    mujoco.mj_forward(scene.model, d)


class ExternalMirror:
    """The simulator's side of ``robot = "external"``: the follower, which frames may be rendered (a fresh
    state not rendered yet), and the health problem when it changes."""

    def __init__(self, robot_id: str, q_min, q_max, stale_s: float) -> None:
        self.follower = JointStateFollower(robot_id, q_min, q_max, stale_s)
        self._rendered_ns = -1
        self._problem: str | None = ""  # "" = not reported yet

    def may_render(self, now_s: float) -> bool:
        pose = self.follower.fresh(now_s)
        return pose is not None and pose.stamp_ns != self._rendered_ns

    def rendered(self) -> None:
        if self.follower.latest is not None:
            self._rendered_ns = self.follower.latest.stamp_ns

    def problem_changed(self, now_s: float) -> tuple[bool, str | None]:
        """(changed, the problem now or None)."""
        problem = self.follower.problem(now_s)
        changed, self._problem = problem != self._problem, problem
        return changed, problem
