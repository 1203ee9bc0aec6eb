"""Small kinematics helpers on the MuJoCo model (no pinocchio at run time; tests cross-check pinocchio).

Used to find the home configuration: the TCP at a chosen point with the paper's fixed orientation
{-pi, -pi/2, 0} (roll, pitch, yaw), i.e. approach axis (TCP z) along base +x and TCP x up.
"""

from __future__ import annotations

import math

import numpy as np

from harvest_core.robot import PAPER_RPY_RAD
from harvest_core.transforms import rpy_matrix  # noqa: F401  (re-exported)

PAPER_TCP_ROTATION = rpy_matrix(*PAPER_RPY_RAD)


def _rotation_error(r_current: np.ndarray, r_target: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) rotating r_current onto r_target."""
    r = r_target @ r_current.T
    angle = math.acos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))
    if angle < 1e-9:
        return np.zeros(3)
    axis = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    n = np.linalg.norm(axis)
    if n < 1e-9:  # angle ~ pi: pick the column with the largest diagonal
        i = int(np.argmax(np.diag(r)))
        axis = (r[:, i] + np.eye(3)[i]) / math.sqrt(max(2 * (1 + r[i, i]), 1e-12))
        return axis * angle
    return axis / n * angle


def solve_site_ik(
    model,
    data,
    site: str,
    qpos_adr: np.ndarray,
    dof_adr: np.ndarray,
    pos: np.ndarray,
    rot: np.ndarray,
    q_init: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    iterations: int = 300,
    tol: float = 1e-7,
) -> tuple[np.ndarray, float]:
    """Damped least-squares IK of a site pose over the given joints; returns (q, final error norm).

    Leaves ``data`` at the solution (kinematics updated)."""
    import mujoco

    sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    q = np.array(q_init, dtype=float)
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    err_norm = math.inf
    for _ in range(iterations):
        data.qpos[qpos_adr] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        e = np.concatenate([pos - data.site_xpos[sid], _rotation_error(data.site_xmat[sid].reshape(3, 3), rot)])
        err_norm = float(np.linalg.norm(e))
        if err_norm < tol:
            break
        mujoco.mj_jacSite(model, data, jacp, jacr, sid)
        j = np.vstack([jacp, jacr])[:, dof_adr]
        lam = 1e-4
        j_pinv = j.T @ np.linalg.inv(j @ j.T + lam * np.eye(6))
        # Null-space pull towards the initial posture keeps the solution in the seed's (elbow-up) branch.
        # The damped pseudo-inverse leaks the pull into the task, so it fades out near the solution.
        pull = 0.1 * min(1.0, err_norm / 1e-2)
        dq = j_pinv @ e + pull * (np.eye(len(q)) - j_pinv @ j) @ (q_init - q)
        q = np.clip(q + dq, q_min, q_max)
    return q, err_norm
