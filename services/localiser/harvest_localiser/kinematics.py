"""Forward kinematics of the Franka Panda: ``t_base_hand(q)`` on harvest_core's :class:`PandaModel`.

The same URDF drives the simulator (docs/conventions.md), so ``t_base_hand(q)`` is the pose MuJoCo gives the
``panda_hand`` body. Joint messages are read by :mod:`harvest_core.joints` (one set of rules for every service).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest.v1 import joint_pb2
from harvest_core.joints import JointMessageError, parse_joint_state
from harvest_core.robot import HAND_FRAME, N_JOINTS, PandaModel, RobotModelError

from .errors import BAD_JOINT_STATE, LocaliserError, Rejected


class HandKinematics:
    """``t_base_hand(q)`` for the seven arm joints; built once at service start (loads the URDF)."""

    def __init__(self, urdf_path: str | Path | None = None, hand_frame: str = HAND_FRAME) -> None:
        try:
            self.model = PandaModel(urdf_path)
            self.frame_id = self.model.frame_id(hand_frame)
        except RobotModelError as exc:
            raise LocaliserError(str(exc)) from exc

    def t_base_hand(self, q: np.ndarray) -> np.ndarray:
        """4x4 pose of the hand frame in ``panda_link0`` for arm joint positions ``q`` (panda_joint1..7)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (N_JOINTS,) or not np.all(np.isfinite(q)):
            raise Rejected(BAD_JOINT_STATE, f"need {N_JOINTS} finite arm joint positions, got {q!r}")
        return self.model.frame_pose(q, self.frame_id)


def arm_positions(msg: joint_pb2.JointState) -> np.ndarray:
    """panda_joint1..7 of a JointState, in that order; Rejected(bad_joint_state) when it breaks the rules."""
    try:
        return parse_joint_state(msg).position_rad
    except JointMessageError as exc:
        raise Rejected(BAD_JOINT_STATE, str(exc)) from None
