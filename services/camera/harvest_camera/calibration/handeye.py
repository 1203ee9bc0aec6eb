"""Eye-in-hand calibration: ``t_hand_camera`` from hand poses (forward kinematics) and board poses (camera).

For every pair of views i, j the board is fixed in the base, so ``A X = X B`` with
``A = inv(t_base_hand_j) @ t_base_hand_i`` and ``B = t_camera_board_j @ inv(t_camera_board_i)``;
``cv2.calibrateHandEye`` solves it with the method chosen. The residual reported is how well each solution
explains the views: the board's pose in the base ``t_base_hand_i @ X @ t_camera_board_i`` should be the same
in every view; its spread (RMS about the mean, translation in mm, rotation in degrees) is the consistency,
comparable across methods without ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import CameraError

METHODS = ("tsai", "park", "horaud", "andreff", "daniilidis")


@dataclass
class HandEyeSolution:
    method: str
    t_hand_camera: np.ndarray
    residual_mm: float  # RMS spread of the board origin in the base frame
    residual_deg: float  # RMS rotation of each view's board pose from their mean


def rotation_angle_deg(r: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def _mean_rotation(rs: list[np.ndarray]) -> np.ndarray:
    u, _, vt = np.linalg.svd(sum(rs))
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def consistency(t_base_hand: list[np.ndarray], t_camera_board: list[np.ndarray], x: np.ndarray) -> tuple[float, float]:
    boards = [a @ x @ b for a, b in zip(t_base_hand, t_camera_board, strict=True)]
    p = np.array([t[:3, 3] for t in boards])
    r_mean = _mean_rotation([t[:3, :3] for t in boards])
    trans = float(np.sqrt(np.mean(np.sum((p - p.mean(axis=0)) ** 2, axis=1)))) * 1e3
    rot = float(np.sqrt(np.mean([rotation_angle_deg(r_mean.T @ t[:3, :3]) ** 2 for t in boards])))
    return trans, rot


def solve(
    t_base_hand: list[np.ndarray], t_camera_board: list[np.ndarray], methods: tuple[str, ...] = METHODS
) -> list[HandEyeSolution]:
    """One solution per method, best (smallest translation residual) first."""
    import cv2

    if len(t_base_hand) != len(t_camera_board):
        raise CameraError("need as many hand poses as board poses")
    if len(t_base_hand) < 3:
        raise CameraError(f"hand-eye needs >= 3 views with distinct rotations, got {len(t_base_hand)}")
    r_g = [t[:3, :3] for t in t_base_hand]
    t_g = [t[:3, 3].reshape(3, 1) for t in t_base_hand]
    r_t = [t[:3, :3] for t in t_camera_board]
    t_t = [t[:3, 3].reshape(3, 1) for t in t_camera_board]
    out = []
    for m in methods:
        flag = getattr(cv2, f"CALIB_HAND_EYE_{m.upper()}")
        r, t = cv2.calibrateHandEye(r_g, t_g, r_t, t_t, method=flag)
        x = np.eye(4)
        x[:3, :3], x[:3, 3] = r, np.ravel(t)
        if not np.all(np.isfinite(x)):
            continue
        mm, deg = consistency(t_base_hand, t_camera_board, x)
        out.append(HandEyeSolution(m, x, mm, deg))
    if not out:
        raise CameraError("every hand-eye method failed (degenerate poses?)")
    return sorted(out, key=lambda s: (s.residual_mm, s.residual_deg))


def error_to(x: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """Translation error (mm) and rotation error (deg) of ``x`` against ``truth``."""
    return float(np.linalg.norm(x[:3, 3] - truth[:3, 3]) * 1e3), rotation_angle_deg(truth[:3, :3].T @ x[:3, :3])
