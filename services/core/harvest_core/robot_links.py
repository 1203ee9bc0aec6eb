"""The whole Panda link tree for visualisation: forward kinematics of every URDF link (arm and fingers) and a
mesh-less drawing of it (cylinders between joint origins, a box hand, box fingers).

Kinematics come from the installed Panda URDF through Pinocchio (the same file :class:`~harvest_core.robot.PandaModel`
loads); nothing about the robot is restated here except how it is drawn. Pinocchio is imported when a
:class:`PandaLinkTree` is built (service start), never at import.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .robot import ARM_JOINTS, BASE_FRAME, HAND_FRAME, N_JOINTS, RobotModelError, resolve_urdf

# How the arm is drawn (style, not kinematics): tube radius, joint-ball radius, and the hand/finger boxes.
LINK_RADIUS_M = 0.045
JOINT_RADIUS_M = 0.055
MIN_SEGMENT_M = 0.02  # joint origins closer than this get a ball, no tube
HAND_BOX_M = (0.06, 0.20, 0.06)  # in panda_hand: x thickness, y across the fingers, z along the approach
FINGER_BOX_M = (0.02, 0.02, 0.05)
FINGER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")


@dataclass(frozen=True)
class LinkShape:
    """One drawing primitive attached to ``link``: ``kind`` cylinder (along its local z), sphere or box, its pose
    in the link frame and its full size (diameters / edge lengths) in metres."""

    link: str
    kind: str
    pose: np.ndarray  # 4x4 in the link frame
    size_m: tuple[float, float, float]


def _z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation whose z axis is ``direction`` (unit)."""
    z = direction / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def rpy_from_matrix(r: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`harvest_core.transforms.rpy_matrix` (R = Rz(yaw) Ry(pitch) Rx(roll)), URDF's rpy."""
    pitch = math.asin(-max(-1.0, min(1.0, float(r[2, 0]))))
    if abs(math.cos(pitch)) > 1e-9:
        return math.atan2(r[2, 1], r[2, 2]), pitch, math.atan2(r[1, 0], r[0, 0])
    return math.atan2(-r[1, 2], r[1, 1]), pitch, 0.0  # gimbal lock: all rotation in roll


class PandaLinkTree:
    """Every link of the Panda URDF (arm, hand, fingers, TCP) with its parent link, FK of all of them at once
    from the seven arm joints and the gripper opening, and the mesh-less drawing."""

    def __init__(self, urdf_path: str | Path | None = None) -> None:
        import pinocchio as pin

        self._pin = pin
        self.urdf_path = resolve_urdf(urdf_path)
        self.model: Any = pin.buildModelFromUrdf(str(self.urdf_path))
        missing = [j for j in (*ARM_JOINTS, *FINGER_JOINTS) if not self.model.existJointName(j)]
        if missing:
            raise RobotModelError(f"urdf_path: {self.urdf_path} lacks joints {missing}")
        self.data: Any = self.model.createData()
        frames = self.model.frames
        self._bodies = [i for i, f in enumerate(frames) if f.type == pin.FrameType.BODY]
        self.links: tuple[str, ...] = tuple(frames[i].name for i in self._bodies)
        if BASE_FRAME not in self.links or HAND_FRAME not in self.links:
            raise RobotModelError(f"urdf_path: {self.urdf_path} has no {BASE_FRAME} / {HAND_FRAME} link")
        body_names = set(self.links)
        self.parent: dict[str, str] = {}
        for i in self._bodies:  # the nearest BODY frame up the frame chain is the parent link
            j = frames[i].parentFrame
            while j != 0 and frames[j].name not in body_names:
                j = frames[j].parentFrame
            if frames[i].name != BASE_FRAME:
                self.parent[frames[i].name] = frames[j].name
        self._arm_q = [self.model.idx_qs[self.model.getJointId(n)] for n in ARM_JOINTS]
        self._finger_q = [self.model.idx_qs[self.model.getJointId(n)] for n in FINGER_JOINTS]
        self._finger_max = float(min(self.model.upperPositionLimit[i] for i in self._finger_q))

    def configuration(self, q_arm: Any, gripper_width_m: float = 0.0) -> np.ndarray:
        """Full Pinocchio configuration: arm joints, and each finger at half the opening (clipped to its range)."""
        q = self._pin.neutral(self.model)
        arm = np.asarray(q_arm, dtype=float)
        if arm.shape != (N_JOINTS,):
            raise ValueError(f"q_arm: need {N_JOINTS} joint positions, got shape {arm.shape}")
        q[self._arm_q] = arm
        q[self._finger_q] = min(max(0.5 * float(gripper_width_m), 0.0), self._finger_max)
        return q

    def link_poses(self, q_arm: Any, gripper_width_m: float = 0.0) -> dict[str, np.ndarray]:
        """4x4 pose of every link in the base frame."""
        self._pin.framesForwardKinematics(self.model, self.data, self.configuration(q_arm, gripper_width_m))
        return {self.model.frames[i].name: self.data.oMf[i].homogeneous.copy() for i in self._bodies}

    def tree_transforms(self, q_arm: Any, gripper_width_m: float = 0.0) -> list[tuple[str, str, np.ndarray]]:
        """(parent, child, t_parent_child) for every link but the base: the TF tree of the URDF."""
        poses = self.link_poses(q_arm, gripper_width_m)
        return [(p, c, np.linalg.inv(poses[p]) @ poses[c]) for c, p in self.parent.items()]

    # ---- drawing -------------------------------------------------------------------------------------------
    def shapes(self) -> list[LinkShape]:
        """Mesh-less drawing: a ball at each arm link origin, a tube from each link to its child's origin (the
        joint placements, constant in the parent frame), a box hand and box fingers."""
        self._pin.framesForwardKinematics(self.model, self.data, self.configuration(np.zeros(N_JOINTS), 0.0))
        poses = {self.model.frames[i].name: self.data.oMf[i].homogeneous.copy() for i in self._bodies}
        out: list[LinkShape] = []
        fingers = {c for c, p in self.parent.items() if p == HAND_FRAME and "finger" in c}
        for child, parent in self.parent.items():
            if parent == HAND_FRAME:  # fingers and the TCP: drawn as boxes / not at all
                continue
            offset = (np.linalg.inv(poses[parent]) @ poses[child])[:3, 3]
            length = float(np.linalg.norm(offset))
            if length < MIN_SEGMENT_M:
                continue
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = _z_to(offset), 0.5 * offset
            out.append(LinkShape(parent, "cylinder", pose, (2 * LINK_RADIUS_M, 2 * LINK_RADIUS_M, length)))
        for link in self.links:
            if link == HAND_FRAME or self.parent.get(link) == HAND_FRAME:
                continue
            out.append(LinkShape(link, "sphere", np.eye(4), (2 * JOINT_RADIUS_M,) * 3))
        hand = np.eye(4)
        hand[2, 3] = 0.5 * HAND_BOX_M[2]
        out.append(LinkShape(HAND_FRAME, "box", hand, HAND_BOX_M))
        for finger in sorted(fingers):
            box = np.eye(4)
            box[2, 3] = 0.5 * FINGER_BOX_M[2]
            out.append(LinkShape(finger, "box", box, FINGER_BOX_M))
        return out

    def meshless_urdf(self) -> str:
        """The installed URDF with every mesh replaced by :meth:`shapes` (visuals) and no collision meshes: a
        description a viewer draws offline, with no package:// files to fetch."""
        root = ET.parse(self.urdf_path).getroot()
        by_link: dict[str, list[LinkShape]] = {}
        for s in self.shapes():
            by_link.setdefault(s.link, []).append(s)
        for link in root.findall("link"):
            for tag in ("visual", "collision"):
                for el in link.findall(tag):
                    link.remove(el)
            for s in by_link.get(link.get("name", ""), []):
                visual = ET.SubElement(link, "visual")
                roll, pitch, yaw = rpy_from_matrix(s.pose[:3, :3])
                ET.SubElement(
                    visual,
                    "origin",
                    xyz=" ".join(f"{v:.6g}" for v in s.pose[:3, 3]),
                    rpy=f"{roll:.6g} {pitch:.6g} {yaw:.6g}",
                )
                geometry = ET.SubElement(visual, "geometry")
                if s.kind == "cylinder":
                    ET.SubElement(geometry, "cylinder", radius=f"{s.size_m[0] / 2:.6g}", length=f"{s.size_m[2]:.6g}")
                elif s.kind == "sphere":
                    ET.SubElement(geometry, "sphere", radius=f"{s.size_m[0] / 2:.6g}")
                else:
                    ET.SubElement(geometry, "box", size=" ".join(f"{v:.6g}" for v in s.size_m))
        return ET.tostring(root, encoding="unicode")
