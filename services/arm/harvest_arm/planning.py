"""Jerk-limited trajectories sampled at the control period.

- :func:`plan_joint_move`: ruckig time-optimal, jerk-limited joint-space move (all joints synchronised),
  sampled every ``dt``. ``Ruckig(7, dt)`` is given the control period (without one ``update()`` never ends).
- :func:`plan_cartesian_line`: a straight TCP line at fixed orientation. The path parameter s (metres along the
  line) follows a 1-DOF ruckig profile under Cartesian limits; each control-period sample of s is tracked by
  IK (seeded by the previous sample). The resulting joint samples are checked against the joint limits and,
  where they exceed them, the Cartesian limits are scaled down and the line re-timed.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from harvest_arm.errors import PlanningError
from harvest_arm.kinematics import PandaKinematics
from harvest_arm.limits import N_JOINTS, JointLimits, check_command, limit_ratios
from harvest_core.robot import ARM_JOINTS


@dataclass(frozen=True)
class CartesianLimits:
    velocity_m_s: float = 0.10
    acceleration_m_s2: float = 0.5
    jerk_m_s3: float = 5.0

    def scaled(self, r: float) -> CartesianLimits:
        return CartesianLimits(self.velocity_m_s / r, self.acceleration_m_s2 / r**2, self.jerk_m_s3 / r**3)


@dataclass
class SampledTrajectory:
    """Joint setpoints every ``dt`` (times from 0); what a backend sends to the robot."""

    times_s: np.ndarray  # (N,)
    positions: np.ndarray  # (N, 7)
    velocities: np.ndarray  # (N, 7)
    accelerations: np.ndarray  # (N, 7)
    planning_ms: float = 0.0
    label: str = ""
    meta: dict = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    @property
    def start(self) -> np.ndarray:
        return self.positions[0]

    @property
    def goal(self) -> np.ndarray:
        return self.positions[-1]

    def __len__(self) -> int:
        return len(self.times_s)

    def sample(self, t_s: float) -> np.ndarray:
        """Position at ``t_s`` (linear between samples; held after the end)."""
        if t_s >= self.times_s[-1]:
            return self.positions[-1]
        if t_s <= 0:
            return self.positions[0]
        k = int(np.searchsorted(self.times_s, t_s, side="right")) - 1
        a = (t_s - self.times_s[k]) / (self.times_s[k + 1] - self.times_s[k])
        return (1 - a) * self.positions[k] + a * self.positions[k + 1]

    def check(self, hard: JointLimits) -> None:
        """Every sample within the hard position/velocity limits (raises LimitViolation)."""
        for q, dq in zip(self.positions, self.velocities, strict=True):
            check_command(q, dq, hard)


def _ruckig_profile(current_p, target_p, current_v, current_a, v_max, a_max, j_max, dt: float):
    """Sample a ruckig trajectory every ``dt`` until it finishes; returns (t, p, v, a) arrays."""
    from ruckig import InputParameter, OutputParameter, Result, Ruckig

    n = len(current_p)
    otg = Ruckig(n, dt)
    inp, out = InputParameter(n), OutputParameter(n)
    inp.current_position = list(map(float, current_p))
    inp.current_velocity = list(map(float, current_v))
    inp.current_acceleration = list(map(float, current_a))
    inp.target_position = list(map(float, target_p))
    inp.target_velocity = [0.0] * n
    inp.target_acceleration = [0.0] * n
    inp.max_velocity = list(map(float, v_max))
    inp.max_acceleration = list(map(float, a_max))
    inp.max_jerk = list(map(float, j_max))
    ts, ps, vs, as_ = (
        [0.0],
        [list(inp.current_position)],
        [list(inp.current_velocity)],
        [list(inp.current_acceleration)],
    )
    max_steps = 1_000_000
    for _ in range(max_steps):
        res = otg.update(inp, out)
        if res not in (Result.Working, Result.Finished):
            raise PlanningError(f"ruckig failed: {res}")
        ts.append(ts[-1] + dt)
        ps.append(list(out.new_position))
        vs.append(list(out.new_velocity))
        as_.append(list(out.new_acceleration))
        out.pass_to_input(inp)
        if res == Result.Finished:
            break
    else:
        raise PlanningError("ruckig did not finish")
    return np.array(ts), np.array(ps), np.array(vs), np.array(as_)


def plan_joint_move(q0, q_goal, limits: JointLimits, dt: float, dq0=None, label: str = "") -> SampledTrajectory:
    """Jerk-limited move from ``q0`` (velocity ``dq0``, default rest) to rest at ``q_goal``."""
    t_wall = time.perf_counter()
    q0 = np.asarray(q0, dtype=float).reshape(N_JOINTS)
    q_goal = np.asarray(q_goal, dtype=float).reshape(N_JOINTS)
    for name, q in (("start", q0), ("goal", q_goal)):
        bad = np.nonzero((q < limits.q_min - 1e-9) | (q > limits.q_max + 1e-9))[0]
        if len(bad):
            i = int(bad[0])
            raise PlanningError(
                f"{label or 'joint move'}: {name} {ARM_JOINTS[i]} = {q[i]:.4f} rad outside "
                f"[{limits.q_min[i]:.4f}, {limits.q_max[i]:.4f}]"
            )
    dq0 = np.zeros(N_JOINTS) if dq0 is None else np.asarray(dq0, dtype=float)
    t, p, v, a = _ruckig_profile(q0, q_goal, dq0, np.zeros(N_JOINTS), limits.v_max, limits.a_max, limits.j_max, dt)
    # The final sample lands exactly on the goal (ruckig finishes within one period).
    p[-1], v[-1], a[-1] = q_goal, 0.0, 0.0
    return SampledTrajectory(t, p, v, a, (time.perf_counter() - t_wall) * 1e3, label)


def plan_cartesian_line(
    kin: PandaKinematics,
    q0,
    p_goal,
    rotation: np.ndarray,
    limits: JointLimits,
    dt: float,
    cartesian: CartesianLimits = CartesianLimits(),
    label: str = "",
    max_retime: int = 6,
) -> SampledTrajectory:
    """Straight TCP line from FK(``q0``) to ``p_goal`` at fixed ``rotation``, starting and ending at rest."""
    t_wall = time.perf_counter()
    q0 = np.asarray(q0, dtype=float).reshape(N_JOINTS)
    p0 = kin.tcp_position(q0)
    p_goal = np.asarray(p_goal, dtype=float).reshape(3)
    length = float(np.linalg.norm(p_goal - p0))
    if length < 1e-6:
        z = np.zeros((1, N_JOINTS))
        return SampledTrajectory(np.zeros(1), q0[None].copy(), z, z.copy(), 0.0, label)
    direction = (p_goal - p0) / length
    # Track the path once on a fine, fixed grid of s; re-timing only re-samples it (IK is the costly part).
    n_grid = max(int(math.ceil(length / 0.002)), 2)
    s_grid = np.linspace(0.0, length, n_grid + 1)
    q_grid = np.empty((len(s_grid), N_JOINTS))
    q = q0
    q_grid[0] = q0
    for i, s in enumerate(s_grid[1:], start=1):
        q = kin.ik_track(p0 + s * direction, rotation, q)
        q_grid[i] = q
    bad = np.nonzero((q_grid < limits.q_min - 1e-9) | (q_grid > limits.q_max + 1e-9))
    if len(bad[0]):
        raise PlanningError(f"{label or 'line'}: path leaves the joint position limits at {ARM_JOINTS[bad[1][0]]}")
    cart = cartesian
    for _ in range(max_retime):
        ts, s, _, _ = _ruckig_profile(
            [0.0], [length], [0.0], [0.0], [cart.velocity_m_s], [cart.acceleration_m_s2], [cart.jerk_m_s3], dt
        )
        s = np.clip(s[:, 0], 0.0, length)
        s[-1] = length
        positions = np.stack([np.interp(s, s_grid, q_grid[:, j]) for j in range(N_JOINTS)], axis=1)
        ratios = limit_ratios(ts, positions, limits)
        worst = max(ratios["velocity"], math.sqrt(ratios["acceleration"]), ratios["jerk"] ** (1 / 3))
        if worst <= 1.0:
            velocities = np.gradient(positions, ts, axis=0)
            velocities[0] = velocities[-1] = 0.0
            accelerations = np.gradient(velocities, ts, axis=0)
            return SampledTrajectory(
                ts,
                positions,
                velocities,
                accelerations,
                (time.perf_counter() - t_wall) * 1e3,
                label,
                {"length_m": length, "cartesian_velocity_m_s": cart.velocity_m_s},
            )
        cart = cart.scaled(worst * 1.05)
    raise PlanningError(f"{label or 'line'}: could not time the line within the joint limits (limit ratios {ratios})")
