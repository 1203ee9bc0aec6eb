"""Facts about the Franka robots that every service shares: joint names, published limits (the paper's Panda and
the FR3, :func:`robot_limits`), the TCP, the paper's fixed orientation, the home pose, the default hand-eye
transform, and the one lookup of the URDF.

numpy only at import; :class:`PandaModel` imports pinocchio when it is built (arm, localiser). The simulator
builds its MJCF from the same URDF (docs/conventions.md), so the three agree on the kinematics.

Published limits (Franka Control Interface documentation, "Robot and interface specifications"): position
limits as in the URDF, velocity 2.175 rad/s (joints 1-4) and 2.61 rad/s (5-7), acceleration
[15, 7.5, 10, 12.5, 15, 20, 20] rad/s^2, jerk [7500, 3750, 5000, 6250, 7500, 10000, 10000] rad/s^3, torque 87 Nm (1-4) and 12 Nm (5-7).
"""

from __future__ import annotations

import functools
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import HarvestError

ARM_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
N_JOINTS = len(ARM_JOINTS)
BASE_FRAME = "panda_link0"
HAND_FRAME = "panda_hand"

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
V_MAX = np.array([2.175] * 4 + [2.61] * 3)
A_MAX = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
J_MAX = np.array([7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0])
TAU_MAX = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])  # Nm

TCP_OFFSET_M = 0.1034  # the TCP is panda_hand translated along its z axis (Franka's default)
PAPER_RPY_RAD = (-math.pi, -math.pi / 2, 0.0)  # paper's fixed TCP orientation: approach along base +x, TCP x up
HOME_TCP_M = (0.35, 0.0, 0.60)  # home: the TCP here with the paper orientation
# IK seed of the home pose: Franka's ready pose pitched by 90 deg at joint 6 (the paper orientation).
HOME_SEED_RAD = (0.0, -0.785, 0.0, -2.356, 0.0, 3.14, 0.785)

# Default hand-eye transform: camera optical frame in panda_hand (docs/conventions.md), Rz(+90 deg) so the image
# is upright at the paper pose. The simulator mounts its camera here; the localiser's config defaults to it.
HAND_EYE_TRANSLATION_M = (0.065, 0.0, 0.045)
HAND_EYE_QUATERNION_XYZW = (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5))
T_HAND_CAMERA = np.array(
    [
        [0.0, -1.0, 0.0, HAND_EYE_TRANSLATION_M[0]],
        [1.0, 0.0, 0.0, HAND_EYE_TRANSLATION_M[1]],
        [0.0, 0.0, 1.0, HAND_EYE_TRANSLATION_M[2]],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


@dataclass(frozen=True)
class RobotLimits:
    """One robot model's published joint limits (rad, rad/s, rad/s^2, rad/s^3, Nm), arrays of length 7."""

    name: str
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    tau_max: np.ndarray
    source: str


PANDA_LIMITS = RobotLimits(
    "panda",
    Q_MIN,
    Q_MAX,
    V_MAX,
    A_MAX,
    J_MAX,
    TAU_MAX,
    "Franka Control Interface documentation, 'Robot and interface specifications' (Franka Emika Robot / Panda)",
)
# Franka Research 3: Franka's "FR3 robot and interface specifications" (FCI documentation, "Limits for Franka
# Research 3", frankarobotics.github.io/docs, the datasheet's joint space table); the same limits are the joint
# ranges of the FR3 description franky-sim ships (fr3.xml, fr3.urdf). Narrower position ranges than the Panda's
# on joints 1, 4, 5, 6 (low end), 7; faster joints 5-7; lower acceleration and jerk. The FR3 also has
# position-dependent velocity limits near the ends of the ranges (the datasheet's formulae), which the planning
# fractions (ArmConfig.velocity_fraction) stay well inside. Its kinematics (DH parameters) are the Panda's: the
# same URDF chain serves both.
FR3_LIMITS = RobotLimits(
    "fr3",
    np.array([-2.7437, -1.7837, -2.9007, -3.0421, -2.8065, 0.5445, -3.0159]),
    np.array([2.7437, 1.7837, 2.9007, -0.1518, 2.8065, 4.5169, 3.0159]),
    np.array([2.62, 2.62, 2.62, 2.62, 5.26, 4.18, 5.26]),
    np.full(7, 10.0),
    np.full(7, 5000.0),
    np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0]),
    "Franka FCI documentation, 'Robot and interface specifications', Limits for Franka Research 3 (joint space)",
)
ROBOT_MODELS: dict[str, RobotLimits] = {m.name: m for m in (PANDA_LIMITS, FR3_LIMITS)}


def robot_limits(robot_model: str) -> RobotLimits:
    """The published limits of ``robot_model`` ("panda" | "fr3")."""
    try:
        return ROBOT_MODELS[robot_model]
    except KeyError:
        raise RobotModelError(f"robot_model: '{robot_model}' is not one of {', '.join(ROBOT_MODELS)}") from None


URDF_RELATIVE = Path("example-robot-data/robots/panda_description/urdf/panda.urdf")


class RobotModelError(HarvestError):
    """The robot description cannot be found or does not describe the Panda's arm (the message says which)."""


def _share_dirs() -> list[Path]:
    out: list[Path] = []
    for base in dict.fromkeys([sys.prefix, *sys.path]):
        if base:
            out += [Path(base) / "cmeel.prefix" / "share", Path(base) / "share"]
    return out


@functools.cache
def panda_urdf_path() -> Path:
    """``panda_description/urdf/panda.urdf`` of the installed example-robot-data (a cmeel wheel)."""
    for share in _share_dirs():
        if (share / URDF_RELATIVE).is_file():
            return share / URDF_RELATIVE
    raise RobotModelError("panda_description/urdf/panda.urdf not found: pip install example-robot-data")


def resolve_urdf(urdf_path: str | Path | None = None) -> Path:
    """``urdf_path`` when given (it must exist), else the installed Panda URDF."""
    if not urdf_path:
        return panda_urdf_path()
    path = Path(urdf_path)
    if not path.is_file():
        raise RobotModelError(f"urdf_path: no such file {path}")
    return path


class PandaModel:
    """Pinocchio model of the seven arm joints (fingers locked) with a ``harvest_tcp`` frame; FK of any frame.

    Loads the URDF: build it at service start, never at import."""

    def __init__(self, urdf_path: str | Path | None = None) -> None:
        import pinocchio as pin

        self._pin = pin
        path = resolve_urdf(urdf_path)
        full = pin.buildModelFromUrdf(str(path))
        missing = [j for j in ARM_JOINTS if not full.existJointName(j)]
        if missing:
            raise RobotModelError(f"urdf_path: {path} lacks joints {missing}")
        locked = [full.getJointId(n) for n in full.names[1:] if n not in ARM_JOINTS]
        self.model: Any = pin.buildReducedModel(full, locked, pin.neutral(full)) if locked else full
        names = tuple(self.model.names[1:])
        if names != ARM_JOINTS:
            raise RobotModelError(f"urdf_path: {path} arm joints are {names}, not {ARM_JOINTS}")
        self.urdf_path = path
        hand = self.model.getFrameId(HAND_FRAME)
        hand_frame = self.model.frames[hand]
        placement = hand_frame.placement * pin.SE3(np.eye(3), np.array([0.0, 0.0, TCP_OFFSET_M]))
        self.tcp_frame = self.model.addFrame(
            pin.Frame("harvest_tcp", hand_frame.parentJoint, hand, placement, pin.FrameType.OP_FRAME)
        )
        self.data: Any = self.model.createData()
        self.lower = self.model.lowerPositionLimit.copy()
        self.upper = self.model.upperPositionLimit.copy()

    def frame_id(self, frame: str) -> int:
        if not self.model.existFrame(frame):
            raise RobotModelError(f"hand_frame: '{frame}' is not a frame of {self.urdf_path.name}")
        return int(self.model.getFrameId(frame))

    def frame_pose(self, q: Any, frame: str | int) -> np.ndarray:
        """4x4 pose of ``frame`` (a name or an id) in the base frame for arm joint positions ``q``."""
        fid = self.frame_id(frame) if isinstance(frame, str) else frame
        self._pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return self.data.oMf[fid].homogeneous.copy()
