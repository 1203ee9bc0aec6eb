"""Forward kinematics of the Franka Panda with pinocchio, from example-robot-data's URDF.

The same URDF drives the simulator (docs/conventions.md), so ``t_base_hand(q)`` is the pose MuJoCo gives the
``panda_hand`` body. The model is reduced to the seven arm joints (the fingers do not move ``panda_hand``).
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

import numpy as np

from .errors import BAD_JOINT_STATE, LocaliserError, Rejected

ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
URDF_RELATIVE = Path("example-robot-data/robots/panda_description/urdf/panda.urdf")


@functools.cache
def panda_urdf_path() -> Path:
    """``panda_description/urdf/panda.urdf`` of the installed example-robot-data (a cmeel wheel)."""
    roots = {Path(sys.prefix), *(Path(p) for p in sys.path if p)}
    for root in roots:
        for share in (root / "cmeel.prefix" / "share", root / "share"):
            if (share / URDF_RELATIVE).is_file():
                return share / URDF_RELATIVE
    raise LocaliserError("panda_description/urdf/panda.urdf not found: pip install example-robot-data")


class PandaKinematics:
    """``t_base_hand(q)`` for the seven arm joints; built once at service start (loads the URDF)."""

    def __init__(self, urdf_path: str | Path | None = None, hand_frame: str = "panda_hand") -> None:
        import pinocchio as pin

        self._pin = pin
        path = Path(urdf_path) if urdf_path else panda_urdf_path()
        if not path.is_file():
            raise LocaliserError(f"urdf_path: no such file {path}")
        full = pin.buildModelFromUrdf(str(path))
        missing = [j for j in ARM_JOINTS if not full.existJointName(j)]
        if missing:
            raise LocaliserError(f"urdf_path: {path} lacks joints {missing}")
        locked = [full.getJointId(n) for n in full.names[1:] if n not in ARM_JOINTS]
        self.model = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
        if not self.model.existFrame(hand_frame):
            raise LocaliserError(f"hand_frame: '{hand_frame}' is not a frame of {path.name}")
        self.frame_id = self.model.getFrameId(hand_frame)
        self.data = self.model.createData()
        self.joint_names = tuple(self.model.names[1:])
        self.q_index = {name: self.model.idx_qs[self.model.getJointId(name)] for name in ARM_JOINTS}
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()

    def t_base_hand(self, q: np.ndarray) -> np.ndarray:
        """4x4 pose of the hand frame in ``panda_link0`` for arm joint positions ``q`` (panda_joint1..7)."""
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise Rejected(BAD_JOINT_STATE, f"need 7 finite arm joint positions, got {q!r}")
        qm = np.zeros(self.model.nq)
        for i, name in enumerate(ARM_JOINTS):
            qm[self.q_index[name]] = q[i]
        self._pin.framesForwardKinematics(self.model, self.data, qm)
        return self.data.oMf[self.frame_id].homogeneous.copy()


def arm_positions(names: list[str] | tuple[str, ...], positions: list[float] | np.ndarray) -> np.ndarray:
    """Pick panda_joint1..7 out of a JointState's (names, position_rad), in that order."""
    if len(names) != len(positions):
        raise Rejected(BAD_JOINT_STATE, f"{len(names)} names but {len(positions)} positions")
    index = {n: i for i, n in enumerate(names)}
    missing = [j for j in ARM_JOINTS if j not in index]
    if missing:
        if not names and len(positions) >= 7:  # unnamed: the convention order
            return np.asarray(positions[:7], dtype=float)
        raise Rejected(BAD_JOINT_STATE, f"joint state lacks {', '.join(missing)}")
    q = np.array([positions[index[j]] for j in ARM_JOINTS], dtype=float)
    if not np.all(np.isfinite(q)):
        raise Rejected(BAD_JOINT_STATE, "non-finite joint position")
    return q
