"""The pinhole camera model every service uses: projection, back-projection (paper eq. 13), the
harvest.v1 CameraIntrinsics message both ways, and the intrinsics of an ideal (MuJoCo) camera from its field of
view.

Pixel coordinates follow OpenCV: (u, v) = (column, row) of pixel centres; the image spans
[-0.5, W - 0.5] x [-0.5, H - 0.5]. Depth is planar (along the optical z axis), as RGB-D cameras report it.
Plumb-bob distortion (k1, k2, p1, p2, k3) is supported through OpenCV (imported only then); without
coefficients the maths is closed-form and exact to rounding.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from harvest.v1 import camera_pb2

from .errors import HarvestError


class CameraModelError(HarvestError):
    """Intrinsics that describe no camera (non-positive size or focal length, unsupported distortion)."""


# Distortion model names (a camera driver's, e.g. librealsense's) and their harvest.v1 values.
DISTORTION_MODELS = {
    "none": camera_pb2.DISTORTION_NONE,
    "plumb_bob": camera_pb2.DISTORTION_PLUMB_BOB,
    "brown_conrady": camera_pb2.DISTORTION_BROWN_CONRADY,
    "inverse_brown_conrady": camera_pb2.DISTORTION_INVERSE_BROWN_CONRADY,
}


@dataclass(frozen=True)
class PinholeCamera:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = ()
    # The model of ``distortion`` (a DISTORTION_MODELS name) as the camera reports it; empty: plumb_bob when there
    # are coefficients, else none. Projection treats the coefficients as plumb-bob (OpenCV's).
    distortion_model: str = ""

    def __post_init__(self) -> None:
        if not self.distortion_model:
            object.__setattr__(self, "distortion_model", "plumb_bob" if self.distortion else "none")
        if self.distortion_model not in DISTORTION_MODELS:
            raise CameraModelError(
                f"intrinsics: unknown distortion model {self.distortion_model!r}; use one of "
                f"{', '.join(DISTORTION_MODELS)}"
            )
        if self.width <= 0 or self.height <= 0:
            raise CameraModelError(f"intrinsics: image size {self.width}x{self.height} must be positive")
        if not (self.fx > 0 and self.fy > 0 and np.isfinite([self.fx, self.fy, self.cx, self.cy]).all()):
            raise CameraModelError(f"intrinsics: fx={self.fx} fy={self.fy} must be positive and finite")
        if self.distortion and len(self.distortion) not in (4, 5, 8):
            raise CameraModelError(f"intrinsics: {len(self.distortion)} distortion coefficients (need 4, 5 or 8)")

    # ---- construction ------------------------------------------------------------------------------------
    @classmethod
    def from_hfov(cls, width: int, height: int, hfov_deg: float) -> PinholeCamera:
        """Square pixels, centred principal point: what a MuJoCo camera with the matching fovy renders."""
        if not 0.0 < hfov_deg < 180.0:
            raise CameraModelError(f"hfov_deg: {hfov_deg} must be in (0, 180)")
        f = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
        return cls(width, height, f, f, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def from_msg(cls, intr: camera_pb2.CameraIntrinsics) -> PinholeCamera:
        dist: tuple[float, ...] = ()
        if intr.distortion_model in (camera_pb2.DISTORTION_PLUMB_BOB, camera_pb2.DISTORTION_BROWN_CONRADY):
            dist = tuple(intr.distortion)
            if not any(dist):
                dist = ()
        elif intr.distortion_model != camera_pb2.DISTORTION_NONE and any(intr.distortion):
            raise CameraModelError(f"intrinsics: distortion model {intr.distortion_model} is not supported")
        return cls(int(intr.width), int(intr.height), intr.fx, intr.fy, intr.cx, intr.cy, dist)

    def to_msg(self) -> camera_pb2.CameraIntrinsics:
        msg = camera_pb2.CameraIntrinsics(
            width=self.width, height=self.height, fx=self.fx, fy=self.fy, cx=self.cx, cy=self.cy
        )
        if self.distortion_model != "none":
            msg.distortion_model = DISTORTION_MODELS[self.distortion_model]
            msg.distortion.extend(float(c) for c in self.distortion)
        return msg

    def scaled_crop(self, x0: int, y0: int, width: int, height: int) -> PinholeCamera:
        """Intrinsics of a crop of this image at (x0, y0)."""
        return replace(self, width=width, height=height, cx=self.cx - x0, cy=self.cy - y0)

    # ---- properties --------------------------------------------------------------------------------------
    @property
    def k(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fovy_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.height / 2.0) / self.fy))

    @property
    def hfov_deg(self) -> float:
        return math.degrees(2.0 * math.atan((self.width / 2.0) / self.fx))

    # ---- geometry ----------------------------------------------------------------------------------------
    def project(self, p_camera: np.ndarray) -> np.ndarray:
        """(..., 3) points in the optical frame -> (..., 2) pixel coordinates (u, v)."""
        p = np.asarray(p_camera, dtype=float)
        if self.distortion:
            import cv2

            flat = p.reshape(-1, 3)
            uv, _ = cv2.projectPoints(flat, np.zeros(3), np.zeros(3), self.k, np.asarray(self.distortion))
            return uv.reshape(*p.shape[:-1], 2)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)

    def normalised(self, uv: np.ndarray) -> np.ndarray:
        """(..., 2) pixels -> (..., 2) undistorted normalised coordinates (x/z, y/z)."""
        uv = np.asarray(uv, dtype=float)
        if self.distortion:
            import cv2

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
