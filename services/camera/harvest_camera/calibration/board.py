"""The ChArUco calibration board: definition, printable image, detection and board pose (``t_camera_board``).

Board frame (OpenCV's): origin at the outer corner of the first square, x along the columns, y along the
rows, z into the board (right-handed), metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import numpy as np

from harvest_core.config import OneOf, Range, check_fields
from harvest_core.errors import ConfigError

from ..errors import CameraError

DICTIONARIES = ("DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_100", "DICT_5X5_250", "DICT_6X6_250")


class BoardNotFound(CameraError):
    """Too few ChArUco corners in the image for a pose."""


@dataclass(frozen=True)
class CharucoSpec:
    squares_x: Annotated[int, Range(ge=3)] = 7  # a ChArUco board needs at least 3 x 3 squares
    squares_y: Annotated[int, Range(ge=3)] = 5
    square_m: float = 0.04
    marker_m: float = 0.03
    dictionary: Annotated[str, OneOf(DICTIONARIES)] = "DICT_5X5_100"

    def __post_init__(self) -> None:
        check_fields(self, "board.")  # the board's flags and table
        if not 0 < self.marker_m < self.square_m:
            raise ConfigError("board.marker_m", "need 0 < marker_m < square_m")

    @property
    def size_m(self) -> tuple[float, float]:
        return self.squares_x * self.square_m, self.squares_y * self.square_m

    @property
    def n_corners(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)

    def board(self):
        import cv2

        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_m, self.marker_m, d)

    def image(self, px_per_square: int = 120, margin_squares: float = 0.5) -> tuple[np.ndarray, float]:
        """A grey uint8 image of the board with a white margin, and its physical size per pixel (m/px).

        Print it at that scale (or texture a plane with it): the squares then measure ``square_m``."""
        margin = int(round(margin_squares * px_per_square))
        w = self.squares_x * px_per_square + 2 * margin
        h = self.squares_y * px_per_square + 2 * margin
        img = self.board().generateImage((w, h), marginSize=margin, borderBits=1)
        return img, self.square_m / px_per_square


@dataclass
class BoardPose:
    t_camera_board: np.ndarray  # 4x4
    n_corners: int
    reprojection_px: float  # RMS over the corners used


def detect(
    gray_or_rgb: np.ndarray, spec: CharucoSpec, k: np.ndarray, dist: np.ndarray | None = None, min_corners: int = 6
) -> BoardPose:
    """Board pose in the camera frame from one image (ChArUco corners, then PnP refined by Levenberg-Marquardt)."""
    import cv2

    img = gray_or_rgb if gray_or_rgb.ndim == 2 else cv2.cvtColor(gray_or_rgb, cv2.COLOR_RGB2GRAY)
    board = spec.board()
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(img)
    n = 0 if ids is None else len(ids)
    if n < min_corners:
        raise BoardNotFound(f"{n} ChArUco corners found, {min_corners} needed")
    obj, pts = board.matchImagePoints(corners, ids)
    if board.checkCharucoCornersCollinear(ids):
        raise BoardNotFound("the detected corners are collinear")
    dist = np.zeros(5) if dist is None else np.asarray(dist, dtype=float)
    ok, rvec, tvec = cv2.solvePnP(obj, pts, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise BoardNotFound("solvePnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj, pts, k, dist, rvec, tvec)
    proj, _ = cv2.projectPoints(obj, rvec, tvec, k, dist)
    rms = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - pts.reshape(-1, 2)) ** 2, axis=1))))
    t = np.eye(4)
    t[:3, :3] = cv2.Rodrigues(rvec)[0]
    t[:3, 3] = tvec.ravel()
    return BoardPose(t, n, rms)
