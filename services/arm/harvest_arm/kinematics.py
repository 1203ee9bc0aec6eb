"""Panda kinematics with pinocchio from the ``example-robot-data`` URDF (docs/conventions.md).

The TCP is ``panda_hand`` translated +0.1034 m along its z axis (Franka's default). IK is damped least squares
on the full TCP pose (position target, fixed orientation: the paper's {-pi, -pi/2, 0} by default), clamped to
the joint limits (less a margin) at every iteration, with restarts from several seeds. A target that no
restart reaches raises :class:`UnreachableError`; one that comes close but does not converge raises
:class:`IKError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harvest_arm.errors import IKError, UnreachableError
from harvest_arm.limits import N_JOINTS, JointLimits
from harvest_core.robot import ARM_JOINTS, PAPER_RPY_RAD, TCP_OFFSET_M, PandaModel  # noqa: F401
from harvest_core.transforms import rpy_matrix  # noqa: F401  (re-exported)

# Distance from the shoulder (joint 2 axis, z = 0.333 m) beyond which no TCP position exists (triangle
# inequality over rigid segments): shoulder-elbow |(0.316, 0.0825)|, elbow-wrist |(0.0825, 0.384)|,
# wrist-TCP |(0.088, 0.107 + 0.1034)|; 1 mm slack.
_SHOULDER = np.array([0.0, 0.0, 0.333])
_MAX_REACH_M = math.hypot(0.316, 0.0825) + math.hypot(0.0825, 0.384) + math.hypot(0.088, 0.107 + TCP_OFFSET_M) + 1e-3


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray
    position_error_m: float
    rotation_error_rad: float
    iterations: int
    restarts: int


class PandaKinematics(PandaModel):
    """FK / Jacobian / IK of the 7 arm joints (fingers locked). Loads the URDF: create at service start."""

    def __init__(
        self, limits: JointLimits, urdf_path: str | Path | None = None, position_margin_rad: float = 0.01
    ) -> None:
        super().__init__(urdf_path)  # RobotModelError when the URDF is missing or not the Panda's
        self.limits = limits
        self.q_low = np.maximum(limits.q_min, self.model.lowerPositionLimit) + position_margin_rad
        self.q_high = np.minimum(limits.q_max, self.model.upperPositionLimit) - position_margin_rad
        self.null_space_gain = 0.1

    # --- forward kinematics -----------------------------------------------------------------------------
    def fk(self, q) -> np.ndarray:
        """4x4 pose of the TCP in the base frame (``t_base_tcp``)."""
        return self.frame_pose(q, self.tcp_frame)

    def tcp_position(self, q) -> np.ndarray:
        return self.fk(q)[:3, 3]

    # --- inverse kinematics -----------------------------------------------------------------------------
    def within_reach(self, position) -> bool:
        return float(np.linalg.norm(np.asarray(position, dtype=float) - _SHOULDER)) <= _MAX_REACH_M

    def reach_check(self, position) -> None:
        """Fast geometric refusal of points beyond the arm's reach (no iteration)."""
        d = float(np.linalg.norm(np.asarray(position, dtype=float) - _SHOULDER))
        if d > _MAX_REACH_M:
            raise UnreachableError(
                f"target {np.round(position, 3).tolist()} is {d:.3f} m from the shoulder, "
                f"beyond the Panda's reach of {_MAX_REACH_M:.3f} m"
            )

    def _solve(
        self,
        position: np.ndarray,
        rotation: np.ndarray,
        q0: np.ndarray,
        max_iterations: int,
        tol_pos: float,
        tol_rot: float,
        damping: float,
        null_space_gain: float | None = None,
    ) -> tuple[np.ndarray, float, float, int]:
        pin = self._pin
        model, data, fid = self.model, self.data, self.tcp_frame
        low, high = self.q_low, self.q_high
        mid, span = (low + high) / 2, high - low
        eye7, eye6 = np.eye(N_JOINTS), np.eye(6)
        gain = self.null_space_gain if null_space_gain is None else null_space_gain
        q = np.clip(q0, low, high)
        ep = er = math.inf
        it = 0
        for it in range(1, max_iterations + 1):  # noqa: B007 - returned after the loop
            pin.framesForwardKinematics(model, data, q)
            m = data.oMf[fid]
            e_pos = position - m.translation
            e_rot = pin.log3(rotation @ m.rotation.T)
            ep, er = float(np.linalg.norm(e_pos)), float(np.linalg.norm(e_rot))
            if ep < tol_pos and er < tol_rot:
                break
            jac = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            e = np.concatenate([e_pos, e_rot])
            # Adaptive damping: large far from the solution (robust near singularities), small close to it.
            lam = damping + 1e-3 * min(float(e @ e), 1.0)
            jinv = jac.T @ np.linalg.inv(jac @ jac.T + lam * eye6)
            # Null-space motion away from the joint limits: clamping alone stalls DLS on a limit (joint 6 sits
            # near its upper limit in the paper orientation).
            grad = (
                1e-3 * (1 / np.maximum(q - low, 1e-3) ** 2 - 1 / np.maximum(high - q, 1e-3) ** 2)
                - 0.1 * (q - mid) / span**2
            )
            dq = jinv @ e + (eye7 - jinv @ jac) @ (gain * grad)
            step = float(np.max(np.abs(dq)))
            if step > 0.3:  # trust region: keep the linearisation valid
                dq *= 0.3 / step
            q = np.clip(q + dq, low, high)
        return q, ep, er, it

    def _continuation(self, position: np.ndarray, rotation: np.ndarray, q0: np.ndarray) -> np.ndarray:
        """Position first, then the orientation weight raised step by step: reaches the edges of the reachable
        set (near full extension, near the base) where the plain 6-D solve from a random seed stalls."""
        pin = self._pin
        model, data, fid = self.model, self.data, self.tcp_frame
        q = np.clip(q0, self.q_low, self.q_high)
        eye6 = np.eye(6)
        for w in (0.0, 0.1, 0.3, 1.0):
            for _ in range(60):
                pin.framesForwardKinematics(model, data, q)
                m = data.oMf[fid]
                e = np.concatenate([position - m.translation, w * pin.log3(rotation @ m.rotation.T)])
                jac = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).copy()
                jac[3:] *= w
                dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * eye6, e)
                step = float(np.max(np.abs(dq)))
                if step > 0.3:
                    dq *= 0.3 / step
                q = np.clip(q + dq, self.q_low, self.q_high)
        return q

    def ik(
        self,
        position,
        rotation: np.ndarray,
        seed=None,
        *,
        tol_pos_m: float = 1e-4,
        tol_rot_rad: float = 1e-3,
        max_iterations: int = 200,
        restarts: int = 30,
        damping: float = 1e-6,
        unreachable_m: float = 5e-3,
    ) -> IKResult:
        """Joint positions putting the TCP at ``position`` with ``rotation`` (3x3, base frame).

        Tries ``seed`` and the middle of the joint ranges first, then random configurations within the limits
        (a deterministic sequence), each pre-solved by :meth:`_continuation`.
        Raises :class:`UnreachableError` when the best residual stays above ``unreachable_m``, else
        :class:`IKError` when it does not reach the tolerances."""
        position = np.asarray(position, dtype=float).reshape(3)
        rotation = np.asarray(rotation, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(position)) and np.all(np.isfinite(rotation))):
            raise IKError("IK target has a non-finite value")
        self.reach_check(position)
        seeds = [] if seed is None else [np.asarray(seed, dtype=float).reshape(N_JOINTS)]
        seeds.append((self.q_low + self.q_high) / 2)
        rng = np.random.default_rng(20240607)  # same restart sequence on every call: reproducible results
        best: tuple[np.ndarray, float, float] | None = None
        total_it = 0
        for k in range(restarts + 1):
            if k < len(seeds):
                q0 = seeds[k]
            else:
                q0 = self._continuation(position, rotation, rng.uniform(self.q_low, self.q_high))
            q, ep, er, it = self._solve(position, rotation, q0, max_iterations, tol_pos_m, tol_rot_rad, damping)
            total_it += it
            if best is None or ep + 0.1 * er < best[1] + 0.1 * best[2]:
                best = (q, ep, er)
            if ep < tol_pos_m and er < tol_rot_rad:
                return IKResult(q, ep, er, total_it, k)
        assert best is not None  # restarts + 1 >= 1 solves ran
        q, ep, er = best
        where = f"target {np.round(position, 4).tolist()}"
        if ep > unreachable_m or er > 0.05:
            raise UnreachableError(
                f"{where} not reachable within the joint limits with the required orientation "
                f"(best residual {ep * 1000:.1f} mm, {math.degrees(er):.1f} deg "
                f"after {restarts + 1} starts)"
            )
        raise IKError(f"{where}: IK did not converge (residual {ep * 1000:.2f} mm, {math.degrees(er):.2f} deg)")

    def ik_track(
        self,
        position,
        rotation: np.ndarray,
        seed,
        *,
        max_joint_step_rad: float = 0.2,
        tol_pos_m: float = 1e-5,
        tol_rot_rad: float = 1e-4,
        lost_m: float = 5e-4,
        lost_rad: float = 5e-3,
    ) -> np.ndarray:
        """IK for a point on a continuous path: from ``seed`` only, no restarts (a restart could jump to
        another branch). Raises :class:`IKError` on non-convergence or a jump larger than the step bound."""
        seed = np.asarray(seed, dtype=float).reshape(N_JOINTS)
        q, ep, er, _ = self._solve(
            np.asarray(position, float),
            np.asarray(rotation, float),
            seed,
            100,
            tol_pos_m,
            tol_rot_rad,
            1e-8,
            null_space_gain=0.0,
        )
        if ep >= lost_m or er >= lost_rad:
            raise IKError(
                f"path point {np.round(position, 4).tolist()} lost by IK tracking "
                f"(residual {ep * 1000:.2f} mm, {math.degrees(er):.2f} deg); near a joint limit?"
            )
        jump = float(np.max(np.abs(q - seed)))
        if jump > max_joint_step_rad:
            raise IKError(f"path point {np.round(position, 4).tolist()} needs a joint jump of {jump:.3f} rad")
        return q
