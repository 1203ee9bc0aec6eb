"""Next-best-view candidates: camera poses around an expected fruit, the arm configuration of each, the choice.

Pure (numpy; :class:`PandaReach` builds the arm's pinocchio model when it is constructed, never at import). A
candidate keeps the camera at ``standoff_m`` from the expected fruit centre, its optical axis through the
centre and the image upright (optical -y as close to base +z as the direction allows: the wrist turns as
little as possible from the paper's home orientation). Directions are the first view's direction turned by
``angle`` in eight compass directions: about the vertical (yaw), the horizontal axis across it (pitch) and
the four diagonals. :func:`choose_views` orders them by predicted exposure and keeps the reachable ones far enough apart.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from harvest_core.robot import T_HAND_CAMERA, TCP_OFFSET_M

log = logging.getLogger(__name__)

UP = np.array([0.0, 0.0, 1.0])
# The eight compass directions of a turn: (yaw, pitch) unit steps, diagonals normalised.
_COMPASS = [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] + [
    (a / math.sqrt(2.0), b / math.sqrt(2.0)) for a in (1.0, -1.0) for b in (1.0, -1.0)
]


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 1e-9:
        raise ValueError(f"{what} has no direction")
    return v / n


def rotation_about(axis: np.ndarray, angle_rad: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle_rad`` about the unit ``axis``."""
    k = _unit(np.asarray(axis, dtype=float), "rotation axis")
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle_rad) * kx + (1.0 - math.cos(angle_rad)) * kx @ kx


def look_at(camera_position_m, target_m, up=UP) -> np.ndarray:
    """4x4 ``t_base_camera`` of an optical frame (z forward, y down) at ``camera_position_m`` looking at
    ``target_m`` with the image upright (optical -y towards ``up``)."""
    p = np.asarray(camera_position_m, dtype=float)
    z = _unit(np.asarray(target_m, dtype=float) - p, "viewing direction")
    up = np.asarray(up, dtype=float)
    y = -(up - up.dot(z) * z)
    if float(np.linalg.norm(y)) < 1e-6:  # looking straight up or down: any upright is as good
        y = -(np.array([1.0, 0.0, 0.0]) - z[0] * z)
    y = _unit(y, "image down")
    x = np.cross(y, z)
    t = np.eye(4)
    t[:3, :3] = np.stack([x, y, z], axis=1)
    t[:3, 3] = p
    return t


def t_tcp_camera(t_hand_camera: np.ndarray = T_HAND_CAMERA) -> np.ndarray:
    """The camera optical frame in the TCP frame (the TCP is ``panda_hand`` + ``TCP_OFFSET_M`` along z)."""
    t_hand_tcp = np.eye(4)
    t_hand_tcp[2, 3] = TCP_OFFSET_M
    return np.linalg.inv(t_hand_tcp) @ np.asarray(t_hand_camera, dtype=float)


@dataclass
class ViewCandidate:
    """One camera pose around the fruit and what is known of it."""

    yaw_deg: float  # the turn of the viewing direction from the first view's: its part about the vertical
    pitch_deg: float  # ... and about the horizontal axis across it (positive: the camera rises, looks down)
    t_base_camera: np.ndarray
    t_base_tcp: np.ndarray
    exposure: float | None = None  # predicted share of the fruit's projected area in view (exposure.py)
    q: np.ndarray | None = None  # arm joints of the pose, when reachable
    refused: str = ""  # why it is not reachable

    @property
    def camera_position_m(self) -> np.ndarray:
        return self.t_base_camera[:3, 3]

    @property
    def direction(self) -> np.ndarray:
        return self.t_base_camera[:3, 2]


def candidates_around(
    centre_m,
    first_camera_m,
    standoff_m: float,
    angles_deg: Sequence[float],
    t_hand_camera: np.ndarray = T_HAND_CAMERA,
) -> list[ViewCandidate]:
    """Eight candidate views per angle, around the line from the first camera position to ``centre_m``."""
    c = np.asarray(centre_m, dtype=float)
    v0 = _unit(c - np.asarray(first_camera_m, dtype=float), "first view direction")
    across = np.cross(v0, UP)
    if float(np.linalg.norm(across)) < 1e-6:
        across = np.array([0.0, 1.0, 0.0])
    across = _unit(across, "pitch axis")
    up = np.cross(across, v0)  # world up made perpendicular to the first direction
    cam_tcp = np.linalg.inv(t_tcp_camera(t_hand_camera))
    out = []
    for angle in angles_deg:
        for dy, dp in _COMPASS:
            # one rotation by exactly ``angle``: about ``up`` (yaw) and about ``-across`` (pitch: a positive
            # pitch tilts the direction down, the camera rises)
            v = rotation_about(dy * up - dp * across, math.radians(angle)) @ v0
            t_cam = look_at(c - standoff_m * v, c)
            out.append(ViewCandidate(round(angle * dy, 3), round(angle * dp, 3), t_cam, t_cam @ cam_tcp))
    return out


def angle_between_deg(a: np.ndarray, b: np.ndarray) -> float:
    cos = float(np.clip(np.dot(_unit(a, "direction"), _unit(b, "direction")), -1.0, 1.0))
    return math.degrees(math.acos(cos))


def choose_views(
    candidates: list[ViewCandidate],
    n: int,
    exposure: Callable[[ViewCandidate], float],
    reach: Callable[[ViewCandidate], np.ndarray | str],
    first_direction: np.ndarray,
    min_separation_deg: float,
) -> list[ViewCandidate]:
    """Up to ``n`` reachable candidates, most exposing first, each at least ``min_separation_deg`` from the
    first view and from the others chosen. ``exposure`` scores a candidate (cheap, so all of them are scored);
    ``reach`` returns the joint positions or why the pose cannot be reached (costly: only as needed). Every
    candidate's ``exposure`` / ``q`` / ``refused`` is filled in as it is looked at."""
    for cand in candidates:
        cand.exposure = float(exposure(cand))
    chosen: list[ViewCandidate] = []
    taken = [np.asarray(first_direction, dtype=float)]
    for cand in sorted(candidates, key=lambda c: -(c.exposure or 0.0)):
        if len(chosen) >= n:
            break
        if any(angle_between_deg(cand.direction, d) < min_separation_deg for d in taken):
            continue
        q = reach(cand)
        if isinstance(q, str):
            cand.refused = q
            continue
        cand.q = q
        chosen.append(cand)
        taken.append(cand.direction)
    return chosen


@dataclass
class PandaReach:
    """Reachability of a TCP pose as the arm service checks it: IK within the joint limits (less the arm's
    position margin) and TCP and camera inside the arm's workspace box. Builds the arm's pinocchio model."""

    workspace_min_m: Sequence[float]
    workspace_max_m: Sequence[float]
    seed_q: np.ndarray | None = None  # IK seed (the home configuration): the nearest branch first
    position_margin_rad: float = 0.01
    ik_restarts: int = 4
    kin: object = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.kin is None:
            from harvest_arm.kinematics import PandaKinematics
            from harvest_arm.limits import FRANKA

            self.kin = PandaKinematics(FRANKA, position_margin_rad=self.position_margin_rad)
        self._lo = np.asarray(self.workspace_min_m, dtype=float)
        self._hi = np.asarray(self.workspace_max_m, dtype=float)

    def inside(self, p: np.ndarray) -> bool:
        return bool(np.all(p >= self._lo) and np.all(p <= self._hi))

    def __call__(self, cand: ViewCandidate) -> np.ndarray | str:
        from harvest_arm.errors import ArmError

        tcp = cand.t_base_tcp[:3, 3]
        for p, what in ((tcp, "TCP"), (cand.camera_position_m, "camera")):
            if not self.inside(p):
                return f"{what} {np.round(p, 3).tolist()} outside the workspace box"
        try:
            res = self.kin.ik(tcp, cand.t_base_tcp[:3, :3], self.seed_q, restarts=self.ik_restarts)  # type: ignore[attr-defined]
        except ArmError as exc:
            return f"IK: {exc}"
        return res.q
