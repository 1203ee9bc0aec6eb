"""The Franka Panda of ``example-robot-data`` as MJCF, with a wide parallel gripper and the hand camera.

Kinematics come from the same URDF pinocchio loads (docs/conventions.md): MuJoCo's URDF importer with
``fusestatic="false"`` keeps every link as a body, so the FK of ``panda_joint1..7`` agrees with pinocchio to
machine precision (tests/sim/test_robot.py). The DAE visual meshes cannot be read by MuJoCo; the STL
collision meshes serve as visuals.

Gripper: the Franka hand opens to 80 mm, less than the paper's largest citrus (90 mm) plus clearance, so
the sim keeps the ``panda_hand`` body and replaces the two Franka fingers with a wider parallel gripper:
two slide joints of 0-60 mm each (0-120 mm opening), 90 mm long padded fingers spanning the TCP
(``panda_hand`` z = 0.1034 m, Franka's default) so a 60-90 mm fruit centred near the TCP is enclosed.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harvest_core.robot import (  # noqa: F401  (Q_MIN, Q_MAX, TCP_OFFSET_M re-exported for the scene and tests)
    ARM_JOINTS,
    HAND_FRAME,
    Q_MAX,
    Q_MIN,
    T_HAND_CAMERA,
    TAU_MAX,
    TCP_OFFSET_M,
    panda_urdf_path,
)
from harvest_core.transforms import quat_wxyz_from_matrix, rpy_matrix

FINGER_JOINTS = ("harvest_finger_left", "harvest_finger_right")


def _camera_quat_wxyz() -> str:
    """MuJoCo camera orientation in the hand (MuJoCo cameras look along -z, y up: optical @ diag(1, -1, -1))."""
    q = quat_wxyz_from_matrix(T_HAND_CAMERA[:3, :3] @ np.diag([1.0, -1.0, -1.0]))
    return " ".join(f"{c:.17g}" for c in q)


# Joint PD gains of the position servos (stiff enough to track within ~1 mrad under gravity compensation).
KP = np.array([4500.0, 4500.0, 3500.0, 3500.0, 2000.0, 2000.0, 2000.0])
KV = np.array([450.0, 450.0, 350.0, 350.0, 200.0, 200.0, 200.0])
TORQUE_LIMIT = TAU_MAX
FINGER_MAX_M = 0.06  # per finger: 0.12 m total opening
FINGER_KP = 800.0  # N/m; the force limit (commanded force) is what stops the fingers on a fruit


def panda_urdf_text(urdf_path: Path | None = None) -> str:
    """The URDF with package:// paths resolved and STL meshes in place of the DAE visuals."""
    path = Path(urdf_path) if urdf_path else panda_urdf_path()
    share = path.parents[3]  # .../share/example-robot-data/robots/panda_description/urdf/panda.urdf
    text = path.read_text()
    text = text.replace("package://example-robot-data/", f"{share.parent / 'example-robot-data'}/")
    text = re.sub(r"meshes/visual/(\w+)\.dae", r"meshes/collision/\1.stl", text)
    mujoco_ext = '<mujoco><compiler fusestatic="false" discardvisual="false" strippath="false"/></mujoco>'
    return re.sub(r"(<robot[^>]*>)", r"\1" + mujoco_ext, text, count=1)


@dataclass(frozen=True)
class GripperGeometry:
    finger_base_z_m: float = 0.0584  # where the Franka fingers attach on panda_hand
    pad_centre_z_m: float = 0.113
    pad_half_length_m: float = 0.045
    pad_half_width_m: float = 0.012
    pad_half_thickness_m: float = 0.005


def _restore_full_precision(root: ET.Element, urdf_text: str) -> None:
    """MjSpec.to_xml prints 6 significant digits (1e-6 rad errors); rewrite body poses from the URDF."""
    urdf = ET.fromstring(urdf_text)
    bodies = {b.get("name"): b for b in root.iter("body")}
    for joint in urdf.iter("joint"):
        child_el, origin = joint.find("child"), joint.find("origin")
        if child_el is None or origin is None or (child := child_el.get("link")) not in bodies:
            continue
        xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        bodies[child].set("pos", " ".join(repr(v) for v in xyz))
        bodies[child].set("quat", " ".join(repr(float(v)) for v in quat_wxyz_from_matrix(rpy_matrix(*rpy))))


def panda_mjcf(
    intrinsics_fovy_deg: float,
    urdf_path: Path | None = None,
    gripper: GripperGeometry = GripperGeometry(),
    urdf_text: str | None = None,
) -> ET.Element:
    """MJCF document root of the Panda with servos, gravity compensation, wide gripper and hand camera.
    ``urdf_text``: another arm under the Panda's link and joint names (the FR3: :mod:`harvest_sim.fr3`)."""
    import mujoco

    urdf_text = urdf_text or panda_urdf_text(urdf_path)
    spec = mujoco.MjSpec.from_string(urdf_text)
    root = ET.fromstring(spec.to_xml())
    _restore_full_precision(root, urdf_text)
    bodies = {b.get("name"): b for b in root.iter("body")}
    hand = bodies[HAND_FRAME]
    for name in ("panda_leftfinger", "panda_rightfinger"):
        hand.remove(bodies[name])
    eq = root.find("equality")
    if eq is not None:  # the finger mimic coupling of the removed Franka fingers
        root.remove(eq)
    for body in root.iter("body"):
        if body.get("name", "").startswith("panda_"):
            body.set("gravcomp", "1")
        for geom in body.findall("geom"):
            if geom.get("contype") == "0":  # visual copy
                geom.set("rgba", "0.92 0.92 0.92 1" if body.get("name") != HAND_FRAME else "0.2 0.2 0.2 1")
            else:  # collision copy: only the hand collides (the paper's workspace is kept free of obstacles)
                geom.set("group", "3")
                if body.get("name") != HAND_FRAME:
                    geom.set("contype", "0")
                    geom.set("conaffinity", "0")
    for joint in root.iter("joint"):
        if joint.get("name") in ARM_JOINTS:
            joint.set("armature", "0.1")
            joint.set("damping", "1.0")
            joint.attrib.pop("actuatorfrcrange", None)
    ET.SubElement(bodies["panda_hand_tcp"], "site", name="tcp", size="0.005", rgba="1 0 0 0")
    ET.SubElement(
        hand,
        "camera",
        name="hand_camera",
        pos=" ".join(map(str, T_HAND_CAMERA[:3, 3])),
        quat=_camera_quat_wxyz(),
        fovy=f"{intrinsics_fovy_deg:.6f}",
    )
    for side, sign in (("left", 1.0), ("right", -1.0)):
        g = gripper
        finger = ET.SubElement(hand, "body", name=f"harvest_finger_{side}_link", pos=f"0 0 {g.finger_base_z_m}")
        ET.SubElement(finger, "inertial", pos="0 0 0.04", mass="0.05", diaginertia="2e-5 2e-5 1e-5")
        ET.SubElement(
            finger,
            "joint",
            name=f"harvest_finger_{side}",
            type="slide",
            axis=f"0 {sign:g} 0",
            range=f"0 {FINGER_MAX_M}",
            damping="5",
            armature="0.01",
        )
        # Pad inner face at y = 0 when closed; the fruit sits between the two pads.
        pad_y = sign * g.pad_half_thickness_m
        pad_z = g.pad_centre_z_m - g.finger_base_z_m
        ET.SubElement(
            finger,
            "geom",
            name=f"harvest_pad_{side}",
            type="box",
            size=f"{g.pad_half_width_m} {g.pad_half_thickness_m} {g.pad_half_length_m}",
            pos=f"0 {pad_y:.4f} {pad_z:.4f}",
            rgba="0.15 0.15 0.15 1",
            friction="1.5 0.02 0.001",
            condim="4",
            solref="0.004 1",
            priority="2",
        )
        arm_len = pad_z - g.pad_half_length_m
        ET.SubElement(
            finger,
            "geom",
            name=f"harvest_finger_{side}_arm",
            type="box",
            size=f"{g.pad_half_width_m} 0.004 {arm_len / 2:.4f}",
            pos=f"0 {sign * 0.004:.4f} {arm_len / 2:.4f}",
            rgba="0.3 0.3 0.3 1",
            contype="0",
            conaffinity="0",
        )
    act = root.find("actuator")
    if act is None:
        act = ET.SubElement(root, "actuator")
    for name, kp, kv, tau in zip(ARM_JOINTS, KP, KV, TORQUE_LIMIT, strict=True):
        ET.SubElement(
            act,
            "position",
            name=f"{name}_servo",
            joint=name,
            kp=f"{kp}",
            kv=f"{kv}",
            forcerange=f"{-tau} {tau}",
            forcelimited="true",
        )
    for side in ("left", "right"):
        ET.SubElement(
            act,
            "position",
            name=f"harvest_finger_{side}_servo",
            joint=f"harvest_finger_{side}",
            kp=f"{FINGER_KP}",
            kv="20",
            forcerange="-70 70",
            forcelimited="true",
            ctrlrange=f"0 {FINGER_MAX_M}",
            ctrllimited="true",
        )
    return root
