"""Joint messages (harvest.v1 JointState, JointTrajectory) to and from arrays in ``ARM_JOINTS`` order.

One set of rules for every reader:
* names select and order the arm joints; extra joints (fingers) are ignored; a missing arm joint is an error;
* a message without names carries exactly the seven arm joints in the convention order (panda_joint1..7);
* positions must match the names one for one; velocities either match them or are absent (zero);
* every value must be finite.
A message breaking a rule raises :class:`JointMessageError` (a ``ValueError`` too) saying which rule.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from harvest.v1 import joint_pb2

from .errors import HarvestError
from .robot import ARM_JOINTS, BASE_FRAME, N_JOINTS


class JointMessageError(HarvestError, ValueError):
    """A joint message cannot be read as the seven arm joints; the message says why."""


def _order(names: Sequence[str], n_values: int, what: str) -> list[int]:
    """Indices into the message's arrays of panda_joint1..7."""
    if not names:
        if n_values != N_JOINTS:
            raise JointMessageError(f"{what} without names must have {N_JOINTS} values, got {n_values}")
        return list(range(N_JOINTS))
    if len(names) != n_values:
        raise JointMessageError(f"{what}: {len(names)} names but {n_values} positions")
    index = {n: i for i, n in enumerate(names)}
    missing = [j for j in ARM_JOINTS if j not in index]
    if missing:
        raise JointMessageError(f"{what} lacks {', '.join(missing)}")
    return [index[j] for j in ARM_JOINTS]


def _finite(a: np.ndarray, what: str) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise JointMessageError(f"{what} has a non-finite value")
    return a


@dataclass(frozen=True)
class ArmJointState:
    """The arm part of a JointState, in ``ARM_JOINTS`` order."""

    stamp_ns: int
    position_rad: np.ndarray
    velocity_rad_s: np.ndarray
    gripper_width_m: float
    gripper_grasped: bool


def joint_state_msg(
    position_rad: Sequence[float] | np.ndarray,
    velocity_rad_s: Sequence[float] | np.ndarray,
    stamp_ns: int,
    seq: int,
    robot_id: str,
    effort_nm: Sequence[float] | np.ndarray = (),
    gripper_width_m: float = 0.0,
    gripper_grasped: bool = False,
    names: Sequence[str] = ARM_JOINTS,
) -> joint_pb2.JointState:
    msg = joint_pb2.JointState(
        names=list(names),
        position_rad=[float(v) for v in position_rad],
        velocity_rad_s=[float(v) for v in velocity_rad_s],
        effort_nm=[float(v) for v in effort_nm],
        gripper_width_m=float(gripper_width_m),
        gripper_grasped=bool(gripper_grasped),
    )
    msg.header.stamp_ns, msg.header.seq = int(stamp_ns), int(seq)
    msg.header.frame_id, msg.header.robot_id = BASE_FRAME, robot_id
    return msg


def parse_joint_state(msg: joint_pb2.JointState) -> ArmJointState:
    names = list(msg.names)
    order = _order(names, len(msg.position_rad), "joint state")
    q = _finite(np.array([msg.position_rad[i] for i in order], dtype=float), "joint state position")
    if len(msg.velocity_rad_s) == len(msg.position_rad):
        dq = _finite(np.array([msg.velocity_rad_s[i] for i in order], dtype=float), "joint state velocity")
    elif not msg.velocity_rad_s:
        dq = np.zeros(N_JOINTS)
    else:
        raise JointMessageError(f"joint state: {len(msg.velocity_rad_s)} velocities for {len(msg.position_rad)}")
    return ArmJointState(int(msg.header.stamp_ns), q, dq, float(msg.gripper_width_m), bool(msg.gripper_grasped))


def trajectory_msg(
    times_s: Sequence[float] | np.ndarray,
    positions: Sequence[Sequence[float]] | np.ndarray,
    velocities: Sequence[Sequence[float]] | np.ndarray | None,
    robot_id: str,
    stamp_ns: int,
    seq: int,
    trajectory_id: int,
    accelerations: Sequence[Sequence[float]] | np.ndarray | None = None,
) -> joint_pb2.JointTrajectory:
    """A trajectory over the arm joints; one point at t = 0 with zero velocity holds a position."""
    msg = joint_pb2.JointTrajectory(names=list(ARM_JOINTS), trajectory_id=trajectory_id)
    msg.header.stamp_ns, msg.header.seq, msg.header.robot_id = int(stamp_ns), int(seq), robot_id
    msg.header.frame_id = BASE_FRAME
    for k, t in enumerate(times_s):
        p = msg.points.add(time_from_start_s=float(t), position_rad=[float(v) for v in positions[k]])
        if velocities is not None:
            p.velocity_rad_s.extend(float(v) for v in velocities[k])
        if accelerations is not None:
            p.acceleration_rad_s2.extend(float(v) for v in accelerations[k])
    return msg


def hold_msg(
    q: Sequence[float] | np.ndarray, robot_id: str, stamp_ns: int, seq: int, trajectory_id: int
) -> joint_pb2.JointTrajectory:
    """Hold ``q``: the single-point trajectory that is our stop."""
    return trajectory_msg([0.0], [list(map(float, q))], [[0.0] * N_JOINTS], robot_id, stamp_ns, seq, trajectory_id)


def parse_trajectory(msg: joint_pb2.JointTrajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (n,), positions (n, 7), velocities (n, 7)) in ``ARM_JOINTS`` order; absent velocities are zero."""
    if not msg.points:
        raise JointMessageError("trajectory has no points")
    names = list(msg.names)
    n = len(names) or N_JOINTS
    times, q, qd = [], [], []
    for k, p in enumerate(msg.points):
        order = _order(names, len(p.position_rad), f"trajectory point {k}")
        if p.velocity_rad_s and len(p.velocity_rad_s) != n:
            raise JointMessageError(f"trajectory point {k}: {len(p.velocity_rad_s)} velocities for {n} joints")
        times.append(p.time_from_start_s)
        q.append([p.position_rad[i] for i in order])
        qd.append([p.velocity_rad_s[i] for i in order] if p.velocity_rad_s else [0.0] * N_JOINTS)
    arrays = np.array(times, dtype=float), np.array(q, dtype=float), np.array(qd, dtype=float)
    for a, what in zip(arrays, ("time", "position", "velocity"), strict=True):
        _finite(a, f"trajectory {what}")
    return arrays
