"""Conversions between the scene's plain data and harvest.v1 messages (protobuf only, no Zenoh)."""

from __future__ import annotations

from harvest.v1 import joint_pb2, perception_pb2, sim_pb2
from harvest_core import joints
from harvest_core.errors import HarvestError
from harvest_core.robot import BASE_FRAME, N_JOINTS
from harvest_core.transforms import set_pose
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


def ground_truth_msg(gt: GroundTruthSample, frame_seq: int, robot_id: str, include_masks: bool) -> sim_pb2.GroundTruth:
    from harvest_core.masks import encode_mask

    msg = sim_pb2.GroundTruth(frame_seq=frame_seq)
    msg.header.stamp_ns = gt.stamp_ns
    msg.header.frame_id = BASE_FRAME
    msg.header.robot_id = robot_id
    set_pose(msg.camera_pose_base, gt.t_base_camera)
    if gt.t_base_tcp is not None:
        set_pose(msg.tcp_pose_base, gt.t_base_tcp)
    msg.gripper_width_m = gt.gripper_width_m
    for f in gt.fruits:
        fs = msg.fruits.add(
            fruit_id=f.fruit_id,
            attached=f.attached,
            in_basket=f.in_basket,
            occlusion_ratio=f.occlusion_ratio,
            occlusion_level=int(f.occlusion_level) if f.occlusion_level else 0,
            fixture_peak_force_n=f.fixture_peak_force_n,
            released_at_s=f.released_at_s,
        )
        fs.pose_base.position.x, fs.pose_base.position.y, fs.pose_base.position.z = map(float, f.position_base)
        q = fs.pose_base.orientation
        q.x, q.y, q.z, q.w = map(float, f.quat_xyzw)
        fs.radii_m.x, fs.radii_m.y, fs.radii_m.z = map(float, f.radii_m)
        if include_masks and f.amodal_mask is not None and f.visible_mask is not None:  # measured together
            fs.amodal_mask.CopyFrom(encode_mask(f.amodal_mask, perception_pb2.MASK_CODEC_BITPACK))
            fs.visible_mask.CopyFrom(encode_mask(f.visible_mask, perception_pb2.MASK_CODEC_BITPACK))
    return msg


GT_MODEL_ID = "sim-ground-truth"


def truth_masks_msg(views, capture, robot_id: str, camera_id: str) -> perception_pb2.InstanceMasks:
    """Ground-truth masks of one frame as ``InstanceMasks``: one instance per fruit with visible pixels,
    ``instance_id`` = fruit id, score 1.0, amodal and visible masks, occlusion ratio; header = the frame's."""
    from harvest_core.masks import bounding_box, encode_mask

    intr = capture.intrinsics
    msg = perception_pb2.InstanceMasks(
        camera_id=camera_id, image_width=intr.width, image_height=intr.height, model_id=GT_MODEL_ID
    )
    msg.header.stamp_ns = capture.stamp_ns
    msg.header.seq = capture.seq
    msg.header.frame_id = f"{camera_id}_optical"
    msg.header.robot_id = robot_id
    for v in views:
        if v.amodal is None or v.visible_px == 0:
            continue
        box = bounding_box(v.amodal.mask)
        if box is None:
            continue
        x, y, w, h = box
        inst = msg.instances.add(
            instance_id=v.index, score=1.0, class_id=0, class_name="citrus", occlusion_ratio=float(v.ratio)
        )
        inst.box.x_min, inst.box.y_min, inst.box.x_max, inst.box.y_max = x, y, x + w, y + h
        inst.amodal_mask.CopyFrom(encode_mask(v.amodal.mask, perception_pb2.MASK_CODEC_BITPACK, crop=box))
        inst.visible_mask.CopyFrom(encode_mask(v.visible, perception_pb2.MASK_CODEC_BITPACK, crop=box))
    return msg
