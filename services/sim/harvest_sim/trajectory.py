"""Joint trajectory playback in sim time: cubic Hermite interpolation between waypoints.

Contract with the arm service (harvest.v1.JointTrajectory): a new trajectory replaces the one in progress;
``time_from_start_s`` counts from when the sim receives it; given velocities are honoured (missing ones are
zero, i.e. stop at the waypoint: the safe reading); a single point at t = 0 holds that position; after the
last point the last position is held. The motion starts where the robot is: a first point at t = 0 (a hold
included) must be within one control period at the velocity limit of the robot's position
(:func:`harvest_core.motion.motion_problem`), else the trajectory is refused and a hold holds where the robot is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest_core.motion import MotionLimits, motion_problem
from harvest_core.robot import J_MAX


class TrajectoryError(ValueError):
    """A trajectory is malformed (wrong size, non-increasing times, non-finite values)."""


def command_problem(
    robot_id: str,
    stamp_ns: int,
    this_robot: str,
    now_ns: int,
    future_tolerance_s: float,
    max_delay_s: float,
) -> tuple[str, str] | None:
    """(counter reason, detail) why a command (trajectory or gripper) with this header must not be executed at
    robot time ``now_ns``, or None.

    A command names its robot and carries the sender's robot-clock stamp (a trajectory's time 0). Refused: one
    for another robot, an unstamped one (what a garbage payload that happens to parse looks like), one stamped
    ahead of the robot clock (forged or mis-synchronised), and one stamped long ago: played, a trajectory started
    seconds in the past would make the robot jump from where it is to the middle of the curve (a sender that
    planned from a stale state, a replay). What a refused *hold* means is the caller's: stopping is never
    refused, but a stale hold must not move the robot back to where it was.
    """
    if robot_id != this_robot:
        return "wrong_robot", f"addressed to robot {robot_id!r}, this is {this_robot!r}"
    if stamp_ns == 0:
        return "unstamped", "no header.stamp_ns (the sender's robot clock)"
    ahead_s = (stamp_ns - now_ns) / 1e9
    if ahead_s > future_tolerance_s:
        return "future_stamp", f"stamped {ahead_s:.3f} s ahead of the robot clock (at most {future_tolerance_s:g} s)"
    if -ahead_s > max_delay_s:
        return "stale_command", f"stamped {-ahead_s:.3f} s in the past of the robot clock (at most {max_delay_s:g} s)"
    return None


@dataclass(frozen=True)
class JointTrajectory:
    times_s: np.ndarray  # (N,) strictly increasing, >= 0
    positions: np.ndarray  # (N, J)
    velocities: np.ndarray  # (N, J)

    @classmethod
    def create(cls, times_s, positions, velocities=None, n_joints: int | None = None) -> JointTrajectory:
        t = np.asarray(times_s, dtype=float).reshape(-1)
        q = np.asarray(positions, dtype=float)
        if q.ndim != 2 or len(t) != q.shape[0] or len(t) == 0:
            raise TrajectoryError(f"need N times and an (N, J) position array, got {t.shape} and {q.shape}")
        if n_joints is not None and q.shape[1] != n_joints:
            raise TrajectoryError(f"expected {n_joints} joints per point, got {q.shape[1]}")
        v = np.zeros_like(q) if velocities is None else np.asarray(velocities, dtype=float)
        if v.shape != q.shape:
            raise TrajectoryError(f"velocities shape {v.shape} != positions shape {q.shape}")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise TrajectoryError("non-finite value in trajectory")
        if t[0] < 0 or np.any(np.diff(t) <= 0):
            raise TrajectoryError("times must be >= 0 and strictly increasing")
        return cls(t, q, v)

    @classmethod
    def hold(cls, q) -> JointTrajectory:
        q = np.asarray(q, dtype=float).reshape(1, -1)
        return cls(np.zeros(1), q, np.zeros_like(q))

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    def sample(self, t_s: float, start_q: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity at ``t_s`` after the start. Before the first point (time > 0) the motion
        starts from ``start_q`` (the position when the trajectory was received) at rest."""
        t, q, v = self.times_s, self.positions, self.velocities
        if t_s >= t[-1]:
            return q[-1].copy(), np.zeros(q.shape[1])
        if t_s < t[0]:
            if start_q is None:
                return q[0].copy(), np.zeros(q.shape[1])
            return _hermite(0.0, t[0], np.asarray(start_q, float), np.zeros(q.shape[1]), q[0], v[0], t_s)
        k = int(np.searchsorted(t, t_s, side="right")) - 1
        return _hermite(t[k], t[k + 1], q[k], v[k], q[k + 1], v[k + 1], t_s)

    def limit_violation(
        self,
        q_min: np.ndarray,
        q_max: np.ndarray,
        v_max: np.ndarray,
        a_max: np.ndarray,
        start_q: np.ndarray | None = None,
        *,
        j_max: np.ndarray = J_MAX,
        step_s: float = 0.01,
        elapsed_s: float = 0.0,
    ) -> str | None:
        """Why the motion the robot would play leaves the robot's limits (None when it does not): the step from
        ``start_q`` (where the robot is) to the reference ``elapsed_s`` into the trajectory, taken in one control
        period ``step_s``, then the interpolated curve (:func:`harvest_core.motion.motion_problem`).

        Checked on the curve the robot will follow, not on the waypoints only: a Hermite segment between two
        in-limit waypoints with large velocities overshoots (waypoints within limits at 200-300 rad/s ran 0.19 rad
        past them). And on its first step whatever the first point's time: a point 1 rad away at t = 0 moved the
        robot 0.99 rad at 3.5x its velocity limit when only the segments after it were checked.
        """
        limits = MotionLimits(q_min, q_max, v_max, a_max, j_max)
        q_now = self.positions[0] if start_q is None else np.asarray(start_q, float)
        return motion_problem(
            self.times_s, self.positions, self.velocities, q_now, limits, step_s=step_s, elapsed_s=elapsed_s
        )

    def running(self, t_s: float, start_q: np.ndarray, tolerance_rad: float = 1e-3) -> bool:
        """Whether the reference still moves at ``t_s`` after the start: before the end, with more than
        ``tolerance_rad`` left to go on some joint (the last milliseconds of a profile that ends at rest are not
        motion: the commander's monitor may see its goal reached a state period before the sim's clock ends)."""
        if t_s >= self.duration_s:
            return False
        q, _ = self.sample(t_s, start_q)
        ahead = self.positions[self.times_s > t_s]  # the waypoints still to come (an out-and-back returns)
        return bool(np.max(np.abs(np.vstack([q[None, :], ahead]) - self.positions[-1])) > tolerance_rad)


def _hermite(t0, t1, q0, v0, q1, v1, t) -> tuple[np.ndarray, np.ndarray]:
    h = t1 - t0
    s = (t - t0) / h
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
    q = h00 * q0 + h10 * h * v0 + h01 * q1 + h11 * h * v1
    qd = (d00 * q0 + d10 * h * v0 + d01 * q1 + d11 * h * v1) / h
    return q, qd
