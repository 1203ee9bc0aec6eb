"""The Panda in front of a calibration board: a textured plane in the MuJoCo cell, for hand-eye calibration.

Kinematic only (joint positions are set, never simulated): ``move_tcp`` solves IK for a TCP pose and places
the arm there, ``render_rgb`` renders the wrist camera, ``t_base_hand`` is the ``panda_hand`` pose (MuJoCo and
pinocchio FK agree to 1e-15) and ``t_hand_camera`` the mount the calibration must recover. The board image
(any grey uint8 picture, e.g. a ChArUco board from harvest_camera.calibration.board) spans ``size_m``.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from harvest_core.robot import ARM_JOINTS, HOME_SEED_RAD, HOME_TCP_M, PAPER_RPY_RAD, Q_MAX, Q_MIN
from harvest_core.transforms import rpy_matrix
from harvest_sim.camera import R_MUJOCOCAM_OPTICAL, Intrinsics
from harvest_sim.robot import panda_mjcf


def _fmt(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


def _exp_so3(w: np.ndarray) -> np.ndarray:
    theta = float(np.linalg.norm(w))
    if theta < 1e-12:
        return np.eye(3)
    k = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / theta
    return np.eye(3) + np.sin(theta) * k + (1 - np.cos(theta)) * k @ k


def _log_so3(r: np.ndarray) -> np.ndarray:
    theta = float(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
    if theta < 1e-12:
        return np.zeros(3)
    w = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (2 * np.sin(theta))
    return w * theta


class CalibrationScene:
    def __init__(
        self,
        board_image: np.ndarray,
        size_m: tuple[float, float],
        board_centre_m: tuple[float, float, float] = (0.80, 0.0, 0.55),
        intrinsics: Intrinsics | None = None,
    ) -> None:
        import cv2
        import mujoco

        from harvest_sim.render import SceneRenderer

        self._mj = mujoco
        self.intrinsics = intrinsics or Intrinsics.from_hfov(640, 480, 65.0)
        intr = self.intrinsics
        root = panda_mjcf(intr.fovy_deg)
        root.set("model", "calibration_cell")
        visual = ET.SubElement(root, "visual")
        ET.SubElement(visual, "global", offwidth=str(intr.width), offheight=str(intr.height))
        ET.SubElement(visual, "quality", offsamples="0")
        ET.SubElement(visual, "map", znear="0.01", zfar="30")
        ET.SubElement(visual, "headlight", ambient="0.6 0.6 0.6", diffuse="0.3 0.3 0.3", specular="0 0 0")
        with tempfile.TemporaryDirectory() as tmp:
            png = Path(tmp) / "board.png"
            cv2.imwrite(str(png), board_image)
            asset = root.find("asset")
            if asset is None:
                asset = ET.SubElement(root, "asset")
            ET.SubElement(asset, "texture", name="board_tex", type="2d", file=str(png))
            ET.SubElement(
                asset,
                "material",
                name="board_mat",
                texture="board_tex",
                texrepeat="1 1",
                texuniform="false",
                specular="0",
                shininess="0",
                reflectance="0",
            )
            world = root.find("worldbody")
            assert world is not None, "an MJCF model has a worldbody"
            ET.SubElement(world, "geom", name="floor", type="plane", size="4 4 0.1", rgba="0.45 0.42 0.38 1")
            # Plane normal (+z local) towards the robot (-x); texture u along -y (world), v along +z.
            body = ET.SubElement(
                world, "body", name="calibration_board", pos=_fmt(board_centre_m), xyaxes="0 -1 0 0 0 1"
            )
            ET.SubElement(
                body,
                "geom",
                name="board",
                type="plane",
                size=_fmt((size_m[0] / 2, size_m[1] / 2, 0.01)),
                material="board_mat",
                contype="0",
                conaffinity="0",
            )
            self.model = mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))
        self.data = mujoco.MjData(self.model)
        m = self.model
        jid = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in ARM_JOINTS]
        self._qadr = np.array([m.jnt_qposadr[j] for j in jid])
        self._dadr = np.array([m.jnt_dofadr[j] for j in jid])
        self._hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "panda_hand")
        self._cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, "hand_camera")
        self._renderer = SceneRenderer(m, "hand_camera", intr.width, intr.height)
        self.q = np.array(HOME_SEED_RAD)
        self.set_q(self.q)
        self.move_tcp(np.array(HOME_TCP_M), rpy_matrix(*PAPER_RPY_RAD))  # the service's home pose

    def set_q(self, q: np.ndarray) -> None:
        self.q = np.asarray(q, dtype=float).copy()
        self.data.qpos[self._qadr] = self.q
        self._mj.mj_forward(self.model, self.data)

    def tcp_pose(self) -> np.ndarray:
        sid = self._mj.mj_name2id(self.model, self._mj.mjtObj.mjOBJ_SITE, "tcp")
        t = np.eye(4)
        t[:3, :3] = self.data.site_xmat[sid].reshape(3, 3)
        t[:3, 3] = self.data.site_xpos[sid]
        return t

    def move_tcp(self, pos: np.ndarray, rot: np.ndarray, step_m: float = 0.02, step_rad: float = 0.08) -> float:
        """IK for the TCP pose (base frame), walked there in small steps from the current pose so that each
        solve starts close to its solution; places the arm there and returns the final IK error."""
        from harvest_sim.kinematics import solve_site_ik

        start = self.tcp_pose()
        pos, rot = np.asarray(pos, dtype=float), np.asarray(rot, dtype=float)
        rel = start[:3, :3].T @ rot
        angle = float(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1)))
        n = max(1, int(np.ceil(max(float(np.linalg.norm(pos - start[:3, 3])) / step_m, angle / step_rad))))
        rvec = _log_so3(rel)
        err = 0.0
        for k in range(1, n + 1):
            s = k / n
            q, err = solve_site_ik(
                self.model,
                self.data,
                "tcp",
                self._qadr,
                self._dadr,
                start[:3, 3] + s * (pos - start[:3, 3]),
                start[:3, :3] @ _exp_so3(s * rvec),
                self.q,
                Q_MIN,
                Q_MAX,
            )
            self.set_q(q)
        return err

    def t_base_hand(self) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = self.data.xmat[self._hand].reshape(3, 3)
        t[:3, 3] = self.data.xpos[self._hand]
        return t

    def t_base_camera(self) -> np.ndarray:
        t = np.eye(4)
        t[:3, :3] = self.data.cam_xmat[self._cam].reshape(3, 3) @ R_MUJOCOCAM_OPTICAL
        t[:3, 3] = self.data.cam_xpos[self._cam]
        return t

    @property
    def t_hand_camera(self) -> np.ndarray:
        """The simulator's camera mount (ground truth for the calibration)."""
        return np.linalg.inv(self.t_base_hand()) @ self.t_base_camera()

    def render_rgb(self) -> np.ndarray:
        rgb, _ = self._renderer.render_rgb_depth(self.data, with_depth=False)
        return rgb.copy()

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> CalibrationScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
