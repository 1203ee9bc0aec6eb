"""harvest_core.joints: one build and one parse of joint messages, with one set of rules for every reader."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvest.v1 import joint_pb2
from harvest_core.joints import (
    JointMessageError,
    hold_msg,
    joint_state_msg,
    parse_joint_state,
    parse_trajectory,
    trajectory_msg,
)
from harvest_core.robot import ARM_JOINTS, BASE_FRAME

Q = np.array([0.1, -0.2, 0.3, -2.0, 0.5, 1.6, 0.7])


def test_joint_state_round_trip() -> None:
    msg = joint_state_msg(Q, Q / 10, 123, 4, "r0", effort_nm=Q * 2, gripper_width_m=0.05, gripper_grasped=True)
    assert (msg.header.stamp_ns, msg.header.seq, msg.header.frame_id, msg.header.robot_id) == (123, 4, BASE_FRAME, "r0")
    s = joint_pb2.JointState.FromString(msg.SerializeToString())
    st = parse_joint_state(s)
    np.testing.assert_array_equal(st.position_rad, Q)
    np.testing.assert_array_equal(st.velocity_rad_s, Q / 10)
    assert (st.stamp_ns, st.gripper_width_m, st.gripper_grasped) == (123, 0.05, True)


def test_names_order_the_joints_and_extra_joints_are_ignored() -> None:
    names = [*reversed(ARM_JOINTS), "panda_finger_joint1"]
    msg = joint_pb2.JointState(names=names, position_rad=[*Q[::-1], 0.04], velocity_rad_s=[*Q[::-1], 0.0])
    st = parse_joint_state(msg)
    np.testing.assert_array_equal(st.position_rad, Q)
    np.testing.assert_array_equal(st.velocity_rad_s, Q)


def test_unnamed_means_the_seven_arm_joints_in_order_and_absent_velocities_are_zero() -> None:
    st = parse_joint_state(joint_pb2.JointState(position_rad=Q.tolist()))
    np.testing.assert_array_equal(st.position_rad, Q)
    np.testing.assert_array_equal(st.velocity_rad_s, np.zeros(7))


@pytest.mark.parametrize(
    ("msg", "says"),
    [
        (joint_pb2.JointState(names=list(ARM_JOINTS[:6]), position_rad=Q[:6].tolist()), "lacks panda_joint7"),
        (joint_pb2.JointState(names=list(ARM_JOINTS), position_rad=Q[:6].tolist()), "7 names but 6 positions"),
        (joint_pb2.JointState(position_rad=[*Q, 0.0]), "without names must have 7 values, got 8"),
        (joint_pb2.JointState(position_rad=[*Q[:6], math.nan]), "non-finite"),
        (joint_pb2.JointState(position_rad=Q.tolist(), velocity_rad_s=[0.0] * 3), "3 velocities for 7"),
    ],
)
def test_a_joint_state_breaking_a_rule_says_which(msg: joint_pb2.JointState, says: str) -> None:
    with pytest.raises(JointMessageError, match=says):
        parse_joint_state(msg)


def test_trajectory_round_trip_and_hold() -> None:
    times = [0.0, 0.5, 1.0]
    q = np.stack([Q, Q + 0.1, Q + 0.2])
    msg = trajectory_msg(times, q, q * 0, "r0", 7, 1, 42, accelerations=q * 0)
    assert (msg.trajectory_id, msg.header.stamp_ns, list(msg.names)) == (42, 7, list(ARM_JOINTS))
    t, pos, vel = parse_trajectory(joint_pb2.JointTrajectory.FromString(msg.SerializeToString()))
    np.testing.assert_array_equal(t, times)
    np.testing.assert_array_equal(pos, q)
    np.testing.assert_array_equal(vel, np.zeros((3, 7)))
    t, pos, vel = parse_trajectory(hold_msg(Q, "r0", 9, 2, 43))
    assert t.tolist() == [0.0] and pos.tolist() == [Q.tolist()] and vel.tolist() == [[0.0] * 7]


def test_a_reordered_trajectory_is_put_back_in_arm_order() -> None:
    msg = joint_pb2.JointTrajectory(names=list(reversed(ARM_JOINTS)))
    msg.points.add(time_from_start_s=0.0, position_rad=Q[::-1].tolist())
    _, pos, vel = parse_trajectory(msg)
    np.testing.assert_array_equal(pos[0], Q)
    np.testing.assert_array_equal(vel[0], np.zeros(7))


@pytest.mark.parametrize(
    ("points", "says"),
    [
        ([], "no points"),
        ([{"position_rad": Q[:6].tolist()}], "point 0: 7 names but 6 positions"),
        ([{"position_rad": Q.tolist(), "velocity_rad_s": [0.0]}], "point 0: 1 velocities for 7 joints"),
        ([{"position_rad": [*Q[:6], math.inf]}], "non-finite"),
    ],
)
def test_a_trajectory_breaking_a_rule_says_which(points: list[dict], says: str) -> None:
    msg = joint_pb2.JointTrajectory(names=list(ARM_JOINTS))
    for p in points:
        msg.points.add(**p)
    with pytest.raises(JointMessageError, match=says):
        parse_trajectory(msg)
