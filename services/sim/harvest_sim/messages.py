"""Conversions between the scene's plain data and harvest.v1 messages (protobuf only, no Zenoh)."""

from __future__ import annotations

import numpy as np

from harvest.v1 import camera_pb2, joint_pb2, perception_pb2, sim_pb2
from harvest_sim.robot import ARM_JOINTS
from harvest_sim.scene import GroundTruthSample, JointStateSample
from harvest_sim.trajectory import JointTrajectory, TrajectoryError
from harvest_sim.tree import quat_from_matrix


class CommandError(ValueError):
    """A command message cannot be executed (wrong joints, malformed points); the reason says why."""


def joint_state_msg(s: JointStateSample, seq: int, robot_id: str) -> joint_pb2.JointState:
    msg = joint_pb2.JointState(
        names=list(s.names),
        position_rad=s.position_rad.tolist(),
        velocity_rad_s=s.velocity_rad_s.tolist(),
        effort_nm=s.effort_nm.tolist(),
        gripper_width_m=s.gripper_width_m,
        gripper_grasped=s.gripper_grasped,
    )
    msg.header.stamp_ns = s.stamp_ns
    msg.header.seq = seq
    msg.header.frame_id = "panda_link0"
    msg.header.robot_id = robot_id
    return msg


def trajectory_from_msg(msg: joint_pb2.JointTrajectory) -> JointTrajectory:
    """Reorder to panda_joint1..7; missing velocities mean zero (stop at the waypoint)."""
    names = list(msg.names) or list(ARM_JOINTS)
    if sorted(names) != sorted(ARM_JOINTS):
        raise CommandError(f"trajectory joints {names} are not {list(ARM_JOINTS)}")
    if not msg.points:
        raise CommandError("trajectory has no points")
    order = [names.index(n) for n in ARM_JOINTS]
    times, q, qd = [], [], []
    for k, p in enumerate(msg.points):
        if len(p.position_rad) != len(names):
            raise CommandError(f"point {k}: {len(p.position_rad)} positions for {len(names)} joints")
        if p.velocity_rad_s and len(p.velocity_rad_s) != len(names):
            raise CommandError(f"point {k}: {len(p.velocity_rad_s)} velocities for {len(names)} joints")
        times.append(p.time_from_start_s)
        q.append([p.position_rad[i] for i in order])
        qd.append([p.velocity_rad_s[i] for i in order] if p.velocity_rad_s else [0.0] * len(order))
    try:
        return JointTrajectory.create(times, q, qd, n_joints=len(ARM_JOINTS))
    except TrajectoryError as exc:
        raise CommandError(str(exc)) from exc


def _pose(msg, t: np.ndarray) -> None:
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in t[:3, 3])
    w, x, y, z = quat_from_matrix(t[:3, :3])
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = x, y, z, w


def ground_truth_msg(gt: GroundTruthSample, frame_seq: int, robot_id: str, include_masks: bool) -> sim_pb2.GroundTruth:
    from harvest_core.masks import encode_mask

    msg = sim_pb2.GroundTruth(frame_seq=frame_seq)
    msg.header.stamp_ns = gt.stamp_ns
    msg.header.frame_id = "panda_link0"
    msg.header.robot_id = robot_id
    _pose(msg.camera_pose_base, gt.t_base_camera)
    if gt.t_base_tcp is not None:
        _pose(msg.tcp_pose_base, gt.t_base_tcp)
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
        if include_masks and f.amodal_mask is not None:
            fs.amodal_mask.CopyFrom(encode_mask(f.amodal_mask, perception_pb2.MASK_CODEC_BITPACK))
            fs.visible_mask.CopyFrom(encode_mask(f.visible_mask, perception_pb2.MASK_CODEC_BITPACK))
    return msg


def intrinsics_msg(intr) -> camera_pb2.CameraIntrinsics:
    return camera_pb2.CameraIntrinsics(
        width=intr.width,
        height=intr.height,
        fx=intr.fx,
        fy=intr.fy,
        cx=intr.cx,
        cy=intr.cy,
        distortion_model=camera_pb2.DISTORTION_NONE,
    )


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
