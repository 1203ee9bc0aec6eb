"""The robot side checks the interpolated trajectory against the Panda's limits (issue 15, item 4)."""

from __future__ import annotations

import numpy as np

from harvest_core.robot import A_MAX, HOME_SEED_RAD, Q_MAX, Q_MIN, V_MAX
from harvest_sim.trajectory import JointTrajectory

HOME = np.array(HOME_SEED_RAD)


def _check(traj, start=HOME):
    return traj.limit_violation(Q_MIN, Q_MAX, V_MAX, A_MAX, start)


def test_waypoints_in_limits_with_huge_velocities_are_refused():
    """The attack: waypoints inside the limits with 200-300 rad/s overshot them by 0.17-0.19 rad."""
    q = np.tile(HOME, (3, 1))
    q[1, 0], q[2, 0] = 2.8, 2.85  # near joint 1's limit (2.8973)
    v = np.zeros_like(q)
    v[1, 0] = 250.0
    why = _check(JointTrajectory.create([0.5, 1.0, 1.5], q, v))
    assert why is not None and "joint 1" in why


def test_a_jump_too_fast_for_the_velocity_limit_is_refused():
    """A single point 1.5 rad away in 0.05 s (4.8x the Franka velocity limit)."""
    q = HOME.copy()
    q[0] += 1.5
    why = _check(JointTrajectory.create([0.05], q[None, :]))
    assert why is not None and "rad/s" in why and "joint 1" in why


def test_a_planned_motion_within_the_limits_passes():
    """A smooth 1 rad move over 2 s, sampled like the arm's trajectories (10 ms), is accepted."""
    t = np.arange(1, 201) * 0.01
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    ds = 0.5 * np.pi / 2.0 * np.sin(np.pi * t / 2.0)
    q = HOME + np.outer(s, np.r_[1.0, np.zeros(6)])
    v = np.outer(ds, np.r_[1.0, np.zeros(6)])
    assert _check(JointTrajectory.create(t, q, v)) is None
    assert _check(JointTrajectory.hold(HOME)) is None


def test_commands_name_their_robot_and_carry_a_fresh_robot_clock_stamp():
    """Found by the frozen-commander test: a commander resumed from a freeze stamped its next trajectory with
    its last (stale) state; the sim honoured the past start and jumped the robot along the curve. And a
    payload that parses as a default GripperCommand closed the gripper."""
    from harvest_sim.trajectory import command_problem

    now = 10_000_000_000

    def check(robot="r", stamp=now):
        why = command_problem(robot, stamp, "r", now, future_tolerance_s=0.2, max_delay_s=0.5)
        return None if why is None else why[0]

    assert check() is None and check(stamp=now - 100_000_000) is None  # ordinary delivery delay: honoured
    assert check(robot="") == "wrong_robot" and check(robot="other") == "wrong_robot"
    assert check(stamp=0) == "unstamped"
    assert check(stamp=1 << 63) == "future_stamp" and check(stamp=now + 100_000_000) is None
    assert check(stamp=now - 2_500_000_000) == "stale_command"


def test_a_trajectory_runs_until_its_reference_has_nothing_left_to_move():
    """The robot side refuses a reset or a gripper command while a trajectory runs (issue 31, attack 7): an
    out-and-back runs at its start and its turn; the last millisecond of a profile that ends at rest does not."""
    t = np.array([1.0, 2.0])
    q = np.vstack([HOME + np.r_[0.1, np.zeros(6)], HOME])
    traj = JointTrajectory.create(t, q)
    assert traj.running(0.0, HOME) and traj.running(1.0, HOME) and traj.running(1.9, HOME)
    assert not traj.running(1.999, HOME) and not traj.running(2.5, HOME)
    assert not JointTrajectory.hold(HOME).running(0.0, HOME)
