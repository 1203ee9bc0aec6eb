"""The robot side's whole-motion check (harvest_core.motion): the step from where the robot is to the first point,
whatever its time, then velocity, acceleration and jerk on the curve the robot plays (issue 31, attack 1)."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_core.motion import HERMITE, LINEAR, PANDA, PANDA_EXACT, motion_problem, reference_at
from harvest_core.robot import HOME_SEED_RAD

HOME = np.array(HOME_SEED_RAD)
J1 = np.r_[1.0, np.zeros(6)]
SIM_STEP_S, FRANKA_STEP_S = 0.01, 0.001


def _check(times, q, v=None, q_now=HOME, **kw):
    kw.setdefault("step_s", SIM_STEP_S)
    return motion_problem(times, q, v, q_now, PANDA, **kw)


@pytest.mark.parametrize("interpolation", [HERMITE, LINEAR])
def test_a_point_one_radian_away_at_time_zero_is_refused(interpolation):
    """The attack: one point (or a first point) at time_from_start = 0, 1 rad away on joint 1, zero velocities:
    the simulator moved the robot 0.99 rad at 3.5x its velocity limit; the check skipped that first step."""
    away = HOME + J1
    one = _check([0.0], away[None, :], interpolation=interpolation)
    first = _check([0.0, 1.0], np.vstack([away, away]), interpolation=interpolation)
    for why in (one, first):
        assert why is not None and why.startswith("joint 1: the first step") and "+1.000 rad" in why, why
        assert "100.0 rad/s" in why  # 1 rad in one 10 ms period
    # the Franka's 1 ms period: its first sample must be within 2.2 mrad of where the robot is
    assert (
        motion_problem([0.0], (HOME + 0.003 * J1)[None, :], None, HOME, PANDA_EXACT, step_s=FRANKA_STEP_S) is not None
    )
    assert motion_problem([0.0], (HOME + 0.002 * J1)[None, :], None, HOME, PANDA_EXACT, step_s=FRANKA_STEP_S) is None


def test_a_hold_where_the_robot_is_and_a_small_settling_offset_pass():
    assert _check([0.0], HOME[None, :]) is None
    assert _check([0.0], (HOME + 0.01 * J1)[None, :]) is None  # the arm's goal tolerance (10 mrad)
    assert _check([0.0], (HOME + 0.03 * J1)[None, :]) is not None  # 3 rad/s over one 10 ms period


def test_a_later_first_point_is_reached_by_a_checked_segment_from_rest():
    """A first point at t > 0 is a Hermite segment from where the robot is, at rest: its velocity, acceleration
    and jerk are checked like every other segment's."""
    assert "moves at" in _check([0.05], (HOME + 1.5 * J1)[None, :])  # 1.5 rad in 50 ms
    why = _check([0.4], (HOME + 0.3 * J1)[None, :])  # 1.1 rad/s: fine; 11 rad/s^2 < 2 x 15: fine; jerk 56 rad/s^3
    assert why is None
    why = _check([0.06], (HOME + 0.02 * J1)[None, :])  # 0.5 rad/s, 33 rad/s^2 > 30: refused on acceleration
    assert why is not None and "accelerates at" in why and "joint 1" in why


def test_jerk_is_checked_on_the_curve():
    """A wiggle within the velocity and acceleration limits whose jerk is far above the Panda's 7500 rad/s^3."""
    w, acc = 1000.0, 20.0  # rad/s, rad/s^2: acceleration within 2 x 15, jerk 20000 > 2 x 7500
    t = np.arange(0, 60) * 0.0002
    s, ds = acc / w**2 * np.sin(w * t), acc / w * np.cos(w * t)
    why = _check(t, HOME + np.outer(s, J1), np.outer(ds, J1))
    assert why is not None and "jerks at" in why and "joint 1" in why, why


def test_a_late_delivery_steps_the_robot_along_its_curve():
    """The simulator honours a start stamped before receipt: the reference jumps to where the curve is by then.
    That step is checked too: a curve within every limit, stamped 0.45 s ago, steps the robot 0.5 rad at once."""
    t = np.array([0.0, 0.5])
    q = np.vstack([HOME, HOME + 0.5 * J1])
    assert _check(t, q) is None  # played from receipt: a 0.5 s move, within the limits
    why = _check(t, q, elapsed_s=0.45)
    assert why is not None and "first step" in why
    ref = reference_at(t, q, np.zeros_like(q), HOME, 0.45)
    assert ref[0] - HOME[0] > 0.45


def test_the_arms_planned_motions_pass_in_both_interpolations():
    """A smooth 1 rad move over 2 s sampled every 10 ms from where the robot is, like the arm's trajectories."""
    t = np.arange(0, 201) * 0.01
    s = 0.5 - 0.5 * np.cos(np.pi * t / 2.0)
    ds = 0.5 * np.pi / 2.0 * np.sin(np.pi * t / 2.0)
    q, v = HOME + np.outer(s, J1), np.outer(ds, J1)
    assert _check(t, q, v) is None
    assert motion_problem(t, q, None, HOME, PANDA_EXACT, step_s=FRANKA_STEP_S, interpolation=LINEAR) is None


def test_positions_and_malformed_input():
    q = np.tile(HOME, (2, 1))
    q[1, 3] = 0.5  # joint 4 must stay below -0.0698
    assert "joint 4 reaches" in _check([0.0, 1.0], q)
    nan = np.tile(HOME, (2, 1))
    nan[1, 2] = np.nan
    assert _check([0.0, 1.0], nan) == "a non-finite value"
    assert "strictly increasing" in _check([0.5, 0.5], np.tile(HOME, (2, 1)))
    assert _check([0.0], np.zeros((1, 6))).startswith("malformed")
