"""Conversions between the scene's plain data and harvest.v1 messages (protobuf only, no Zenoh)."""

from __future__ import annotations

import numpy as np

from harvest.v1 import joint_pb2, perception_pb2, sim_pb2
from harvest_core import joints
from harvest_core.errors import HarvestError
from harvest_core.robot import BASE_FRAME, N_JOINTS
from harvest_core.transforms import quat_wxyz_from_matrix
from harvest_sim.scene import GroundTruthSample, JointStateSample
from harvest_sim.trajectory import JointTrajectory, TrajectoryError


class CommandError(HarvestError, ValueError):
    """A command message cannot be executed (wrong joints, malformed points); the reason says why."""


def joint_state_msg(s: JointStateSample, seq: int, robot_id: str) -> joint_pb2.JointState:
    return joints.joint_state_msg(
        s.position_rad,
        s.velocity_rad_s,
        s.stamp_ns,
        seq,
        robot_id,
        effort_nm=s.effort_nm,
        gripper_width_m=s.gripper_width_m,
        gripper_grasped=s.gripper_grasped,
        names=s.names,
    )


def trajectory_from_msg(msg: joint_pb2.JointTrajectory) -> JointTrajectory:
    """Reorder to panda_joint1..7 (harvest_core.joints rules); missing velocities mean zero (stop there)."""
    try:
        times, q, qd = joints.parse_trajectory(msg)
        return JointTrajectory.create(times, q, qd, n_joints=N_JOINTS)
    except (joints.JointMessageError, TrajectoryError) as exc:
        raise CommandError(str(exc)) from exc


def _pose(msg, t: np.ndarray) -> None:
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in t[:3, 3])
    w, x, y, z = quat_wxyz_from_matrix(t[:3, :3])
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = x, y, z, w


def ground_truth_msg(gt: GroundTruthSample, frame_seq: int, robot_id: str, include_masks: bool) -> sim_pb2.GroundTruth:
    from harvest_core.masks import encode_mask

    msg = sim_pb2.GroundTruth(frame_seq=frame_seq)
    msg.header.stamp_ns = gt.stamp_ns
    msg.header.frame_id = BASE_FRAME
    msg.header.robot_id = robot_id
    _pose(msg.camera_pose_base, gt.t_base_camera)
    for f in gt.fruits:
        fs = msg.fruits.add(
            fruit_id=f.fruit_id,
            attached=f.attached,
            in_basket=f.in_basket,
            occlusion_ratio=f.occlusion_ratio,
            occlusion_level=int(f.occlusion_level) if f.occlusion_level else 0,
        )
        fs.pose_base.position.x, fs.pose_base.position.y, fs.pose_base.position.z = map(float, f.position_base)
        q = fs.pose_base.orientation
        q.x, q.y, q.z, q.w = map(float, f.quat_xyzw)
        fs.radii_m.x, fs.radii_m.y, fs.radii_m.z = map(float, f.radii_m)
        if include_masks and f.amodal_mask is not None:
            fs.amodal_mask.CopyFrom(encode_mask(f.amodal_mask, perception_pb2.MASK_CODEC_BITPACK))
            fs.visible_mask.CopyFrom(encode_mask(f.visible_mask, perception_pb2.MASK_CODEC_BITPACK))
    return msg
