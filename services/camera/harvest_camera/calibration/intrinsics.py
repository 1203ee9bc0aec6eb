"""Intrinsics from ChArUco views (``harvest calibrate intrinsics``), for a camera without factory intrinsics."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest_core.camera import PinholeCamera

from ..errors import CameraError
from .board import CharucoSpec


@dataclass
class IntrinsicsResult:
    intrinsics: PinholeCamera
    rms_px: float  # OpenCV's RMS reprojection error over every corner
    views_used: int


def calibrate_intrinsics(images: list[np.ndarray], spec: CharucoSpec, min_corners: int = 8) -> IntrinsicsResult:
    """Pinhole + 5 distortion coefficients (k1, k2, p1, p2, k3) from images of the board (grey or RGB)."""
    import cv2

    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    obj_pts: list[np.ndarray] = []
    img_pts: list[np.ndarray] = []
    size = (0, 0)
    for img in images:
        gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        size = (gray.shape[1], gray.shape[0])
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < min_corners or board.checkCharucoCornersCollinear(ids):
            continue
        obj, pts = board.matchImagePoints(corners, ids)
        obj_pts.append(obj.astype(np.float32))
        img_pts.append(pts.astype(np.float32))
    if len(obj_pts) < 4:
        raise CameraError(f"intrinsics need >= 4 views with >= {min_corners} corners, got {len(obj_pts)}")
    rms, k, dist, _, _ = cv2.calibrateCamera(obj_pts, img_pts, size, None, None)
    d = tuple(float(v) for v in np.ravel(dist)[:5])
    fx, fy, cx, cy = float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2])
    intr = PinholeCamera(size[0], size[1], fx, fy, cx, cy, distortion=d, distortion_model="plumb_bob")
    return IntrinsicsResult(intr, float(rms), len(obj_pts))
