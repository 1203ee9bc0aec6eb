"""Rotations and rigid transforms shared by the services (numpy only).

Conventions (docs/conventions.md): 4x4 homogeneous matrices ``t_<to>_<from>``; roll/pitch/yaw as
R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (ROS); quaternions (x, y, z, w) on the wire (REP 103); MuJoCo's own XML
uses (w, x, y, z), hence the explicit names.
"""

from __future__ import annotations

import math

import numpy as np


def vec3(v) -> np.ndarray:
    """A message's 3-vector (``harvest.v1.Vec3``, a pose's ``position``: anything with x, y, z) as a float array."""
    return np.array([v.x, v.y, v.z], dtype=float)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) @ Ry(pitch) @ Rx(roll) (ROS convention)."""
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw),
                              math.sin(yaw))  # fmt: skip
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def quat_wxyz_from_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z), stable for every rotation (Shepperd's method)."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    out = np.array(q)
    return out / np.linalg.norm(out)


def quat_xyzw_from_matrix(r: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> unit quaternion (x, y, z, w), the wire order (REP 103)."""
    w, x, y, z = quat_wxyz_from_matrix(r)
    return float(x), float(y), float(z), float(w)


def matrix_from_quat_xyzw(q_xyzw) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix."""
    x, y, z, w = (float(v) for v in q_xyzw)
    return matrix_from_quat_wxyz((w, x, y, z))


def matrix_from_quat_wxyz(q_wxyz) -> np.ndarray:
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def transform_points(t_to_from: np.ndarray, p_from: np.ndarray) -> np.ndarray:
    """Apply a 4x4 transform to (..., 3) points."""
    p = np.asarray(p_from, dtype=float)
    return p @ t_to_from[:3, :3].T + t_to_from[:3, 3]


def set_pose(pose, t: np.ndarray) -> None:
    """Write the 4x4 transform ``t`` into a pose message with ``position`` (x, y, z) and ``orientation``
    (x, y, z, w) fields: ``harvest.v1.Pose`` or ``foxglove.Pose``."""
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in t[:3, 3])
    o = pose.orientation
    o.x, o.y, o.z, o.w = quat_xyzw_from_matrix(t[:3, :3])


def pose_matrix(pose) -> np.ndarray:
    """The 4x4 transform of a pose message (the inverse of :func:`set_pose`)."""
    p, o = pose.position, pose.orientation
    return transform_from((p.x, p.y, p.z), (o.x, o.y, o.z, o.w))


def transform_from(translation_m, quaternion_xyzw) -> np.ndarray:
    """4x4 homogeneous transform from a translation and a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(v) for v in quaternion_xyzw)
    t = np.eye(4)
    t[:3, :3] = matrix_from_quat_wxyz((w, x, y, z))
    t[:3, 3] = translation_m
    return t
