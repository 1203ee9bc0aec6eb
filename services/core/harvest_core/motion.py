"""The robot side's check of a whole motion: from where the robot is, through every point of a trajectory.

One pure function (numpy only) for every robot side: the simulator (which plays a trajectory as cubic Hermite
segments) and the Franka backend (which plays it linearly between its samples at 1 kHz). What it checks is the
motion the robot would execute, not the points alone:

- **The first step.** The robot is at ``q_now`` when the trajectory arrives. A first point later than the start
  is reached by a segment from ``q_now`` at rest, checked like every other segment. A first point at (or before)
  the start, ``time_from_start = 0`` included, puts the robot's reference there at once: the reference steps
  from ``q_now`` to the trajectory within one control period ``step_s`` of the robot side, and that step must
  stay within the velocity limit (|step| / ``step_s``). With the simulator's 10 ms period that is 22 mrad on
  joints 1-4; with libfranka's 1 ms, 2.2 mrad. A point 1 rad away at t = 0 is a step of 100 rad/s (sim).
- **The curve.** Positions, velocities, accelerations and jerks along the interpolated curve, against the
  Panda's published limits (:mod:`harvest_core.robot`) with per-kind tolerances (an interpolated jerk-limited
  profile overshoots its acceleration a little).

A step is a position discontinuity: its acceleration and jerk are the servo's to absorb (the simulator's PD
servo, libfranka's joint impedance); what bounds them is the bound on the step itself. A velocity discontinuity
(a new trajectory from rest for a moving robot) is what a stop is, and a stop is never refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .robot import A_MAX, J_MAX, Q_MAX, Q_MIN, V_MAX

HERMITE, LINEAR = "hermite", "linear"


@dataclass(frozen=True)
class MotionLimits:
    """Per-joint limits (rad, rad/s, rad/s^2, rad/s^3) and the tolerances the check allows past them: positions
    by ``position_tol_rad``, velocities, accelerations and jerks by a share of the limit."""

    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    j_max: np.ndarray
    position_tol_rad: float = 0.005
    velocity_tol: float = 0.05
    acceleration_tol: float = 1.0
    jerk_tol: float = 1.0


# The simulator's check: it plays Hermite segments between the points, whose interpolation of a sampled
# jerk-limited profile overshoots the acceleration and jerk a little.
PANDA = MotionLimits(Q_MIN, Q_MAX, V_MAX, A_MAX, J_MAX)
# What a backend playing exactly the checked samples uses (the Franka's linear interpolation): no overshoot.
PANDA_EXACT = MotionLimits(
    Q_MIN, Q_MAX, V_MAX, A_MAX, J_MAX, position_tol_rad=1e-9, velocity_tol=1e-6, acceleration_tol=1e-6, jerk_tol=1e-6
)


def _hermite_basis(s):
    h = (2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2)
    d = (6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s)
    e = (12 * s - 6, 6 * s - 4, -12 * s + 6, 6 * s - 2)
    return h, d, e


def _played(times, positions, velocities, q_now):
    """The points the robot plays: a first point after the start is reached from ``q_now`` at rest."""
    if times[0] > 0:
        times = np.concatenate(([0.0], times))
        positions = np.vstack([q_now[None, :], positions])
        velocities = np.vstack([np.zeros((1, positions.shape[1])), velocities])
    return times, positions, velocities


def reference_at(times_s, positions, velocities, q_now, t_s: float, interpolation: str = HERMITE) -> np.ndarray:
    """The robot's reference position ``t_s`` after the trajectory's start (held after its end)."""
    t, q, v = _played(
        np.asarray(times_s, float).reshape(-1),
        np.asarray(positions, float),
        np.asarray(velocities, float),
        np.asarray(q_now, float),
    )
    if t_s >= t[-1]:
        return q[-1].copy()
    if t_s <= t[0]:
        return q[0].copy()
    k = int(np.searchsorted(t, t_s, side="right")) - 1
    h = t[k + 1] - t[k]
    s = (t_s - t[k]) / h
    if interpolation == LINEAR:
        return (1 - s) * q[k] + s * q[k + 1]
    (h00, h10, h01, h11), _, _ = _hermite_basis(s)
    return h00 * q[k] + h10 * h * v[k] + h01 * q[k + 1] + h11 * h * v[k + 1]


def _hermite_curve(t, q, v, samples_per_segment):
    """Positions, velocities, accelerations at sample times of every segment, and each segment's jerk."""
    h = np.diff(t)[:, None, None]  # (K, 1, 1)
    sv = np.linspace(0.0, 1.0, samples_per_segment + 1)[None, :, None]  # (1, m, 1)
    q0, q1, v0, v1 = q[:-1, None, :], q[1:, None, :], v[:-1, None, :], v[1:, None, :]
    (h00, h10, h01, h11), (d00, d10, d01, d11), (e00, e10, e01, e11) = _hermite_basis(sv)
    pos = h00 * q0 + h10 * h * v0 + h01 * q1 + h11 * h * v1
    vel = (d00 * q0 + d10 * h * v0 + d01 * q1 + d11 * h * v1) / h
    acc = (e00 * q0 + e10 * h * v0 + e01 * q1 + e11 * h * v1) / h**2
    jerk = (12 * (q[:-1] - q[1:]) + 6 * np.diff(t)[:, None] * (v[:-1] + v[1:])) / np.diff(t)[:, None] ** 3
    times = t[:-1, None] + sv[..., 0] * np.diff(t)[:, None]
    n = q.shape[1]
    return pos.reshape(-1, n), vel.reshape(-1, n), acc.reshape(-1, n), times.ravel(), jerk, t[:-1]


def _linear_curve(t, q):
    """Finite differences of the samples, from rest before the first and to rest after the last."""
    dt = np.diff(t)[:, None]
    vel = np.diff(q, axis=0) / dt  # per segment
    zero = np.zeros((1, q.shape[1]))
    vv = np.vstack([zero, vel, zero])  # rest, segments, rest
    gaps = np.concatenate(([dt[0, 0]], dt[:, 0], [dt[-1, 0]]))
    junction_dt = 0.5 * (gaps[:-1] + gaps[1:])[:, None]  # one per sample
    acc = np.diff(vv, axis=0) / junction_dt  # at each sample
    aa = np.vstack([zero, acc, zero])
    jerk = np.diff(aa, axis=0) / gaps[:, None]  # between junctions
    jerk_t = np.concatenate(([t[0]], t[:-1], [t[-1]]))
    return q, vel, acc, t, jerk, jerk_t, t[:-1]


def _outside(pos, times, limits: MotionLimits) -> str | None:
    bad = (pos < limits.q_min - limits.position_tol_rad) | (pos > limits.q_max + limits.position_tol_rad)
    if not bad.any():
        return None
    i, j = np.argwhere(bad)[0]
    return (
        f"joint {j + 1} reaches {pos[i, j]:.3f} rad at t={times[i]:.3f} s, "
        f"limits [{limits.q_min[j]:.3f}, {limits.q_max[j]:.3f}]"
    )


def _first(mask, values, times, limit, what: str, unit: str, fmt: str) -> str | None:
    if not mask.any():
        return None
    i, j = np.argwhere(mask)[0]
    x = values[i, j]
    return (
        f"joint {j + 1} {what} {x:{fmt}} {unit} at t={times[min(i, len(times) - 1)]:.3f} s, "
        f"limit {limit[j]:{fmt}} {unit} ({abs(x) / limit[j]:.2f}x)"
    )


def motion_problem(
    times_s,
    positions,
    velocities,
    q_now,
    limits: MotionLimits = PANDA,
    *,
    step_s: float,
    elapsed_s: float = 0.0,
    interpolation: str = HERMITE,
    samples_per_segment: int = 16,
) -> str | None:
    """Why the robot must not execute this motion (None when it may), in words naming the joint and the limit.

    ``times_s`` (N,), ``positions`` and ``velocities`` (N, 7): the trajectory; ``q_now``: where the robot is;
    ``step_s``: the robot side's control period (its reference changes at most once per period); ``elapsed_s``:
    how far into the trajectory the robot starts (the simulator honours a start stamped before receipt);
    ``interpolation``: how the robot plays it (:data:`HERMITE` or :data:`LINEAR`, velocities unused)."""
    t = np.asarray(times_s, dtype=float).reshape(-1)
    q = np.asarray(positions, dtype=float)
    v = np.zeros_like(q) if velocities is None else np.asarray(velocities, dtype=float)
    q_now = np.asarray(q_now, dtype=float).reshape(-1)
    n = len(limits.v_max)
    if q.ndim != 2 or q.shape != (len(t), n) or v.shape != q.shape or len(t) == 0 or q_now.shape != (n,):
        return f"malformed: {len(t)} times, positions {q.shape}, velocities {v.shape}, state {q_now.shape}"
    if not (
        np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.all(np.isfinite(v)) and np.all(np.isfinite(q_now))
    ):
        return "a non-finite value"
    if t[0] < 0 or np.any(np.diff(t) <= 0):
        return "times must be >= 0 and strictly increasing"
    if not step_s > 0:
        raise ValueError(f"step_s must be > 0, got {step_s}")
    why = _outside(q, t, limits)  # the points themselves first: the plainest reason
    if why is not None:
        return why
    # The first step: the reference jumps from where the robot is to where the trajectory puts it on receipt.
    ref = reference_at(t, q, v, q_now, max(0.0, elapsed_s), interpolation)
    step_v = np.abs(ref - q_now) / step_s
    fast = step_v > limits.v_max * (1 + limits.velocity_tol)
    if fast.any():
        j = int(np.argmax(fast))
        return (
            f"joint {j + 1}: the first step, from where the robot is, is {ref[j] - q_now[j]:+.3f} rad in one "
            f"{step_s * 1e3:g} ms period ({step_v[j]:.1f} rad/s, limit {limits.v_max[j]:.2f} rad/s; at most "
            f"{limits.v_max[j] * (1 + limits.velocity_tol) * step_s:.4f} rad)"
        )
    t, q, v = _played(t, q, v, q_now)
    if len(t) < 2:  # a hold: its one step is checked above
        pos, times = q, t
        curve = None
    elif interpolation == LINEAR:
        pos, vel, acc, times, jerk, jerk_t, vel_t = _linear_curve(t, q)
        curve = (vel, vel_t, acc, jerk, jerk_t)
    else:
        pos, vel, acc, times, jerk, jerk_t = _hermite_curve(t, q, v, samples_per_segment)
        curve = (vel, times, acc, jerk, jerk_t)
    why = _outside(pos, times, limits)
    if why is not None:
        return why
    if curve is None:
        return None
    vel, vel_t, acc, jerk, jerk_t = curve
    for values, vt, limit, tol, what, unit, fmt in (
        (vel, vel_t, limits.v_max, limits.velocity_tol, "moves at", "rad/s", ".2f"),
        (acc, times, limits.a_max, limits.acceleration_tol, "accelerates at", "rad/s^2", ".1f"),
        (jerk, jerk_t, limits.j_max, limits.jerk_tol, "jerks at", "rad/s^3", ".0f"),
    ):
        why = _first(np.abs(values) > limit * (1 + tol), values, vt, limit, what, unit, fmt)
        if why is not None:
            return why
    return None
