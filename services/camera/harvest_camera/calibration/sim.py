"""Hand-eye calibration in simulation: the Panda moves its wrist camera through a set of poses in front of a
ChArUco board textured on a plane of the MuJoCo cell (harvest-sim, imported here only)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from harvest_core.robot import HAND_EYE_TRANSLATION_M, PAPER_RPY_RAD, TCP_OFFSET_M
from harvest_core.transforms import rpy_matrix

from .board import BoardNotFound, CharucoSpec, detect
from .handeye import METHODS, HandEyeSolution, error_to, solve

log = logging.getLogger(__name__)

# Nominal mount (docs/conventions.md), used only to aim the camera at the board when planning poses.
NOMINAL_CAMERA_IN_HAND_M = np.array(HAND_EYE_TRANSLATION_M)
PAPER_R = rpy_matrix(*PAPER_RPY_RAD)  # approach along base +x, TCP x up


def _rx(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass(frozen=True)
class PosePlan:
    """Views of the board: the camera aimed at ``board_centre_m`` from ``distance_m``, tilted and rolled."""

    board_centre_m: tuple[float, float, float] = (0.95, 0.0, 0.80)
    n_poses: int = 15
    distance_m: tuple[float, float] = (0.40, 0.55)
    tilt_deg: float = 20.0  # about the camera's x and y (the approach axis swings by up to this)
    roll_deg: float = 30.0  # about the approach axis
    seed: int = 0

    def tcp_poses(self) -> list[tuple[np.ndarray, np.ndarray]]:
        rng = np.random.default_rng(self.seed)
        c = np.asarray(self.board_centre_m)
        out = []
        for i in range(self.n_poses):
            # the first view is straight on; then spread tilts and rolls (distinct rotation axes matter)
            a, b = np.radians(rng.uniform(-self.tilt_deg, self.tilt_deg, 2)) if i else (0.0, 0.0)
            r = math.radians(rng.uniform(-self.roll_deg, self.roll_deg)) if i else 0.0
            rot = PAPER_R @ _rx(a) @ _ry(b) @ _rz(r)
            d = rng.uniform(*self.distance_m)
            cam = c - d * rot[:, 2]
            hand = cam - rot @ NOMINAL_CAMERA_IN_HAND_M
            out.append((hand + rot @ np.array([0.0, 0.0, TCP_OFFSET_M]), rot))
        return out


@dataclass
class SimCalibration:
    solutions: list[HandEyeSolution]
    truth: np.ndarray  # the simulator's mount
    views_used: int
    views_skipped: list[str] = field(default_factory=list)
    reprojection_px: float = 0.0  # mean RMS board reprojection error over the views used

    @property
    def best(self) -> HandEyeSolution:
        return self.solutions[0]

    def errors(self) -> dict[str, tuple[float, float]]:
        return {s.method: error_to(s.t_hand_camera, self.truth) for s in self.solutions}


@dataclass
class SimViews:
    """Rendered wrist-camera views of the board with the hand pose of each (forward kinematics)."""

    images: list[np.ndarray]
    t_base_hand: list[np.ndarray]
    qs: list[np.ndarray]  # the arm configuration of each view
    indices: list[int]  # pose index in the plan of each view
    skipped: list[str]
    truth: np.ndarray  # the simulator's t_hand_camera
    k: np.ndarray  # the simulator camera's (distortion-free) camera matrix


def render_views(
    plan: PosePlan = PosePlan(), spec: CharucoSpec = CharucoSpec(), width: int = 640, height: int = 480
) -> SimViews:
    from harvest_sim.calibration_scene import CalibrationScene
    from harvest_sim.camera import Intrinsics

    img, m_per_px = spec.image()
    size = (img.shape[1] * m_per_px, img.shape[0] * m_per_px)
    intr = Intrinsics.from_hfov(width, height, 65.0)
    out = SimViews([], [], [], [], [], np.eye(4), intr.k)
    with CalibrationScene(img, size, plan.board_centre_m, intr) as scene:
        poses = plan.tcp_poses()
        for i, (pos, rot) in enumerate(poses):
            scene.move_tcp(poses[0][0], poses[0][1])  # from the straight-on view: each IK walk starts alike
            err = scene.move_tcp(pos, rot)
            if err > 1e-5:
                out.skipped.append(f"view {i}: unreachable (IK error {err:.1e})")
                continue
            out.images.append(scene.render_rgb())
            out.t_base_hand.append(scene.t_base_hand())
            out.qs.append(scene.q.copy())
            out.indices.append(i)
        out.truth = scene.t_hand_camera
    return out


def calibrate_in_sim(
    plan: PosePlan = PosePlan(),
    spec: CharucoSpec = CharucoSpec(),
    methods: tuple[str, ...] = METHODS,
    width: int = 640,
    height: int = 480,
    save_views: str | None = None,
) -> SimCalibration:
    views = render_views(plan, spec, width, height)
    hands, boards, rms = [], [], []
    skipped = list(views.skipped)
    if save_views:
        import json
        from pathlib import Path

        from .views import write_view

        out = Path(save_views)
        out.mkdir(parents=True, exist_ok=True)
        k = views.k
        (out / "intrinsics.json").write_text(
            json.dumps({"width": width, "height": height, "fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2]})
        )
    for i, rgb, hand in zip(views.indices, views.images, views.t_base_hand, strict=True):
        if save_views:
            write_view(out, i, rgb, hand)
        try:
            pose = detect(rgb, spec, views.k)
        except BoardNotFound as exc:
            skipped.append(f"view {i}: {exc}")
            continue
        hands.append(hand)
        boards.append(pose.t_camera_board)
        rms.append(pose.reprojection_px)
    for s in skipped:
        log.info("%s", s)
    solutions = solve(hands, boards, methods)
    return SimCalibration(solutions, views.truth, len(hands), skipped, float(np.mean(rms)) if rms else 0.0)
