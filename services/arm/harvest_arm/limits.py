"""Franka Panda joint limits and the pure safety check applied to every command sent to the robot.

The published limits themselves live in :mod:`harvest_core.robot`. Planning uses conservative fractions of these (:meth:`JointLimits.scaled`); :func:`check_command` checks the
full published position/velocity limits, which no command may ever leave.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest_arm.errors import LimitViolation
from harvest_core.robot import A_MAX, ARM_JOINTS, J_MAX, N_JOINTS, Q_MAX, Q_MIN, V_MAX, robot_limits


@dataclass(frozen=True)
class JointLimits:
    """Per-joint limits, arrays of length 7 (rad, rad/s, rad/s^2, rad/s^3)."""

    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray

    @classmethod
    def franka(cls) -> JointLimits:
        return cls(Q_MIN.copy(), Q_MAX.copy(), V_MAX.copy(), A_MAX.copy(), J_MAX.copy())

    @classmethod
    def for_model(cls, robot_model: str) -> JointLimits:
        """The published limits of ``robot_model`` ("panda" | "fr3", :func:`harvest_core.robot.robot_limits`)."""
        m = robot_limits(robot_model)
        return cls(m.q_min.copy(), m.q_max.copy(), m.v_max.copy(), m.a_max.copy(), m.j_max.copy())

    def scaled(
        self, velocity: float, acceleration: float, jerk: float, position_margin_rad: float = 0.0
    ) -> JointLimits:
        """Conservative limits for planning: fractions of v/a/j and positions shrunk by a margin."""
        for name, f in (("velocity", velocity), ("acceleration", acceleration), ("jerk", jerk)):
            if not 0.0 < f <= 1.0:
                raise ValueError(f"{name} fraction {f} must be in (0, 1]")
        return JointLimits(
            self.q_min + position_margin_rad,
            self.q_max - position_margin_rad,
            self.v_max * velocity,
            self.a_max * acceleration,
            self.j_max * jerk,
        )


FRANKA = JointLimits.franka()


def check_command(q, dq, limits: JointLimits = FRANKA, tolerance: float = 1e-9) -> None:
    """Raise :class:`LimitViolation` unless joint positions ``q`` and velocities ``dq`` are within limits.

    Pure and cheap: called on every point of every trajectory before it is sent."""
    q = np.asarray(q, dtype=float)
    dq = np.asarray(dq, dtype=float)
    if q.shape != (N_JOINTS,) or dq.shape != (N_JOINTS,):
        raise LimitViolation(f"command must have {N_JOINTS} positions and velocities, got {q.shape}, {dq.shape}")
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
        raise LimitViolation("command has a non-finite value")
    low = np.nonzero(q < limits.q_min - tolerance)[0]
    high = np.nonzero(q > limits.q_max + tolerance)[0]
    for i in (*low, *high):
        raise LimitViolation(
            f"{ARM_JOINTS[i]} position {q[i]:.4f} rad outside [{limits.q_min[i]:.4f}, {limits.q_max[i]:.4f}]"
        )
    fast = np.nonzero(np.abs(dq) > limits.v_max + tolerance)[0]
    for i in fast:
        raise LimitViolation(f"{ARM_JOINTS[i]} velocity {dq[i]:.4f} rad/s exceeds {limits.v_max[i]:.4f}")


def limit_ratios(times_s: np.ndarray, positions: np.ndarray, limits: JointLimits) -> dict[str, float]:
    """Largest |value| / limit over a sampled trajectory for velocity, acceleration and jerk
    (finite differences of the positions). Values <= 1 mean the samples respect the limits."""
    t = np.asarray(times_s, dtype=float)
    q = np.asarray(positions, dtype=float)
    out = {"velocity": 0.0, "acceleration": 0.0, "jerk": 0.0}
    if len(t) < 2:
        return out
    dt = np.diff(t)[:, None]
    v = np.diff(q, axis=0) / dt
    out["velocity"] = float(np.max(np.abs(v) / limits.v_max))
    if len(t) >= 3:
        a = np.diff(v, axis=0) / dt[1:]
        out["acceleration"] = float(np.max(np.abs(a) / limits.a_max))
        if len(t) >= 4:
            j = np.diff(a, axis=0) / dt[2:]
            out["jerk"] = float(np.max(np.abs(j) / limits.j_max))
    return out
