"""Pinhole camera: projection and back-projection in the optical frame (paper eq. 13).

Pixel coordinates follow OpenCV: (u, v) = (column, row) of pixel centres. Depth is planar (along the optical
z axis), as RGB-D cameras report it. Plumb-bob distortion (k1, k2, p1, p2, k3) is supported through OpenCV;
without coefficients the maths is closed-form and exact to rounding.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from harvest.v1 import camera_pb2

from .errors import LocaliserError


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.width <= 0 or self.height <= 0:
            raise LocaliserError(f"intrinsics: image size {self.width}x{self.height} must be positive")
        if not (self.fx > 0 and self.fy > 0 and np.isfinite([self.fx, self.fy, self.cx, self.cy]).all()):
            raise LocaliserError(f"intrinsics: fx={self.fx} fy={self.fy} must be positive and finite")
        if self.distortion and len(self.distortion) not in (4, 5, 8):
            raise LocaliserError(f"intrinsics: {len(self.distortion)} distortion coefficients (need 4, 5 or 8)")

    @classmethod
    def from_msg(cls, intr: camera_pb2.CameraIntrinsics) -> PinholeCamera:
        dist: tuple[float, ...] = ()
        if intr.distortion_model in (camera_pb2.DISTORTION_PLUMB_BOB, camera_pb2.DISTORTION_BROWN_CONRADY):
            dist = tuple(intr.distortion)
            if not any(dist):
                dist = ()
        elif intr.distortion_model != camera_pb2.DISTORTION_NONE and any(intr.distortion):
            raise LocaliserError(f"intrinsics: distortion model {intr.distortion_model} is not supported")
        return cls(int(intr.width), int(intr.height), intr.fx, intr.fy, intr.cx, intr.cy, dist)

    @property
    def k(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, p_camera: np.ndarray) -> np.ndarray:
        """(..., 3) points in the optical frame -> (..., 2) pixel coordinates (u, v)."""
        p = np.asarray(p_camera, dtype=float)
        if self.distortion:
            flat = p.reshape(-1, 3)
            uv, _ = cv2.projectPoints(flat, np.zeros(3), np.zeros(3), self.k, np.asarray(self.distortion))
            return uv.reshape(*p.shape[:-1], 2)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)

    def normalised(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) pixels -> (..., 2) undistorted normalised coordinates (x/z, y/z)."""
        uv = np.asarray(uv, dtype=float)
        if self.distortion:
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
            xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.k, np.asarray(self.distortion), criteria=crit)
            return xy.reshape(uv.shape)
        return np.stack([(uv[..., 0] - self.cx) / self.fx, (uv[..., 1] - self.cy) / self.fy], axis=-1)

    def back_project(self, uv: np.ndarray, depth_m: np.ndarray | float) -> np.ndarray:
        """Pixels and planar depths -> (..., 3) points in the optical frame (inverse of :meth:`project`)."""
        xy = self.normalised(uv)
        z = np.asarray(depth_m, dtype=float)
        return np.concatenate([xy * z[..., None], np.broadcast_to(z, xy.shape[:-1])[..., None]], axis=-1)

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """(..., 3) unit viewing rays through pixels."""
        xy = self.normalised(uv)
        d = np.concatenate([xy, np.ones(xy.shape[:-1] + (1,))], axis=-1)
        return d / np.linalg.norm(d, axis=-1, keepdims=True)


def transform_points(t_to_from: np.ndarray, p_from: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (..., 3) points."""
    p = np.asarray(p_from, dtype=float)
    return p @ t_to_from[:3, :3].T + t_to_from[:3, 3]
