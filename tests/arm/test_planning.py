import numpy as np
import pytest

from harvest_arm.config import ArmConfig
from harvest_arm.errors import LimitViolation, PlanningError
from harvest_arm.limits import FRANKA, check_command, limit_ratios
from harvest_arm.planning import CartesianLimits, plan_cartesian_line, plan_joint_move

DT = 0.01
TOL = 1e-6  # relative, for floating-point round-off at the limit itself


def _planning_limits():
    c = ArmConfig()
    return FRANKA.scaled(c.velocity_fraction, c.acceleration_fraction, c.jerk_fraction, c.position_margin_rad)


def _assert_within(traj, limits):
    for q, dq in zip(traj.positions, traj.velocities, strict=True):
        check_command(q, dq, FRANKA)  # the hard safety check on every point sent
        assert np.all(q >= limits.q_min - 1e-9) and np.all(q <= limits.q_max + 1e-9)
        assert np.all(np.abs(dq) <= limits.v_max * (1 + TOL))
    assert np.all(np.abs(traj.accelerations) <= limits.a_max * (1 + TOL))
    ratios = limit_ratios(traj.times_s, traj.positions, limits)  # finite differences of what is sent
    assert ratios["velocity"] <= 1 + TOL, ratios
    assert ratios["acceleration"] <= 1 + TOL, ratios
    assert ratios["jerk"] <= 1 + TOL, ratios


def test_every_sample_of_random_joint_moves_respects_the_limits():
    limits = _planning_limits()
    rng = np.random.default_rng(0)
    for _ in range(50):
        q0, q1 = rng.uniform(limits.q_min, limits.q_max, (2, 7))
        traj = plan_joint_move(q0, q1, limits, DT)
        _assert_within(traj, limits)
        np.testing.assert_allclose(traj.positions[0], q0)
        np.testing.assert_allclose(traj.goal, q1)
        assert np.all(np.diff(traj.times_s) == pytest.approx(DT))
        np.testing.assert_allclose(traj.velocities[-1], 0.0, atol=1e-12)


def test_joint_move_is_time_optimal_for_the_binding_joint():
    limits = _planning_limits()
    q0 = np.array([0.0, 0.0, 0.0, -1.5, 0.0, 1.5, 0.0])
    q1 = q0.copy()
    q1[0] += 2.0
    traj = plan_joint_move(q0, q1, limits, DT)
    # Velocity-limited move: the duration is at least distance / v_max and not far above it.
    assert 2.0 / limits.v_max[0] < traj.duration_s < 2.0 / limits.v_max[0] + 1.0


def test_joint_move_outside_the_limits_is_refused_naming_the_joint():
    limits = _planning_limits()
    q = np.zeros(7)
    q[3] = -1.0
    bad = q.copy()
    bad[5] = 4.0
    with pytest.raises(PlanningError, match="panda_joint6"):
        plan_joint_move(q, bad, limits, DT)


def test_cartesian_line_stays_on_the_line_with_fixed_orientation_within_limits(kin, paper_rotation):
    limits = _planning_limits()
    seed = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 3.14, 0.785])
    rng = np.random.default_rng(3)
    planned = 0
    for _ in range(12):
        target = rng.uniform([0.5, -0.15, 0.5], [0.7, 0.15, 0.72])
        q_pre = kin.ik(target - [0.15, 0, 0], paper_rotation, seed).q
        try:
            traj = plan_cartesian_line(
                kin, q_pre, target + [0.02, 0, 0], paper_rotation, limits, DT, CartesianLimits(0.1, 0.5, 5.0)
            )
        except PlanningError:
            continue
        planned += 1
        _assert_within(traj, limits)
        p0 = kin.tcp_position(q_pre)
        axis = (target + [0.02, 0, 0] - p0) / np.linalg.norm(target + [0.02, 0, 0] - p0)
        for q in traj.positions[:: max(1, len(traj) // 40)]:
            t = kin.fk(q)
            d = t[:3, 3] - p0
            assert np.linalg.norm(d - (d @ axis) * axis) < 1e-3  # on the line
            np.testing.assert_allclose(t[:3, :3], paper_rotation, atol=2e-3)
        np.testing.assert_allclose(kin.tcp_position(traj.goal), target + [0.02, 0, 0], atol=1e-4)
    assert planned >= 10


def test_check_command_names_the_joint_and_the_value():
    q = np.array([0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0])
    check_command(q, np.zeros(7))
    fast = np.zeros(7)
    fast[4] = 2.7
    with pytest.raises(LimitViolation, match=r"panda_joint5 velocity 2.7000 rad/s exceeds 2.6100"):
        check_command(q, fast)
    out = q.copy()
    out[3] = 0.1
    with pytest.raises(LimitViolation, match="panda_joint4 position"):
        check_command(out, np.zeros(7))
    with pytest.raises(LimitViolation, match="non-finite"):
        check_command(np.full(7, np.nan), np.zeros(7))
    with pytest.raises(LimitViolation, match="7 positions"):
        check_command(np.zeros(6), np.zeros(6))


def test_published_limits_are_franka_datasheet_values():
    np.testing.assert_allclose(FRANKA.v_max, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(FRANKA.a_max, [15, 7.5, 10, 12.5, 15, 20, 20])
    np.testing.assert_allclose(FRANKA.j_max, [7500, 3750, 5000, 6250, 7500, 10000, 10000])
    with pytest.raises(ValueError, match="velocity fraction"):
        FRANKA.scaled(1.5, 0.5, 0.5)
