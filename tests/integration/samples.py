"""One fully populated sample of every harvest.v1 message carried on a stream (deterministic)."""

from __future__ import annotations

import numpy as np
from google.protobuf.message import Message

from harvest.v1 import (
    arm_pb2,
    camera_pb2,
    harvester_pb2,
    health_pb2,
    joint_pb2,
    perception_pb2,
    sim_pb2,
    targets_pb2,
    views_pb2,
)
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.masks import encode_mask


def _header(msg: Message, seq: int) -> None:
    msg.header.stamp_ns = 1_700_000_000_000_000_000 + seq
    msg.header.seq = seq
    msg.header.frame_id = "panda_link0"
    msg.header.robot_id = "spine"


def samples() -> dict[str, Message]:
    rng = np.random.default_rng(7)
    rgb = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
    depth = rng.integers(0, 4000, (48, 64), dtype=np.uint16)
    intr = intrinsics_msg(64, 48, 50.0, 51.0, 31.5, 23.5, [0.1, -0.01, 0.0, 0.0, 0.001])
    out: dict[str, Message] = {}
    out["rgbd"] = encode_rgbd(rgb, depth, intr, stamp_ns=123, seq=4, robot_id="spine")

    js = joint_pb2.JointState(gripper_width_m=0.08, gripper_grasped=True)
    _header(js, 1)
    js.names.extend(f"panda_joint{i}" for i in range(1, 8))
    js.position_rad.extend(np.linspace(-1, 1, 7).tolist())
    js.velocity_rad_s.extend([0.1] * 7)
    js.effort_nm.extend([1.5] * 7)
    out["joint_state"] = js

    traj = joint_pb2.JointTrajectory(trajectory_id=9)
    _header(traj, 2)
    traj.names.extend(js.names)
    for k in range(3):
        p = traj.points.add(time_from_start_s=0.01 * k)
        p.position_rad.extend([0.1 * k] * 7)
        p.velocity_rad_s.extend([0.2] * 7)
        p.acceleration_rad_s2.extend([0.3] * 7)
    out["joint_trajectory"] = traj

    grip = joint_pb2.GripperCommand(width_m=0.02, speed_m_s=0.1, force_n=20.0, command_id=3)
    _header(grip, 3)
    out["gripper_command"] = grip

    mask = np.zeros((48, 64), bool)
    mask[10:30, 20:45] = True
    masks = perception_pb2.InstanceMasks(camera_id="wrist", image_width=64, image_height=48, model_id="gda-yolo11n")
    _header(masks, 4)
    inst = masks.instances.add(instance_id=0, score=0.9, class_id=0, class_name="citrus", occlusion_ratio=0.25)
    inst.box.x_min, inst.box.y_min, inst.box.x_max, inst.box.y_max = 20, 10, 45, 30
    inst.amodal_mask.CopyFrom(encode_mask(mask))
    inst.visible_mask.CopyFrom(encode_mask(mask, perception_pb2.MASK_CODEC_RLE))
    masks.timings.preprocess_ms, masks.timings.inference_ms, masks.timings.postprocess_ms = 1.0, 20.0, 2.0
    out["masks"] = masks
    truth = perception_pb2.InstanceMasks()
    truth.CopyFrom(masks)
    truth.model_id = "sim-ground-truth"
    truth.instances[0].score = 1.0
    out["sim_masks"] = truth
    poses = sim_pb2.GroundTruth(frame_seq=4)
    _header(poses, 4)
    fruit = poses.fruits.add(fruit_id=0, attached=True, occlusion_ratio=-1.0)
    fruit.pose_base.position.x, fruit.pose_base.orientation.w = 0.6, 1.0
    fruit.radii_m.x = fruit.radii_m.y = fruit.radii_m.z = 0.035
    poses.camera_pose_base.orientation.w = 1.0
    out["sim_truth"] = poses

    targets = targets_pb2.PickingTargets(ttl_ns=2_000_000_000, output_seq=5)
    _header(targets, 5)
    t = targets.targets.add(instance_id=0, depth_m=0.45, quality=0.8, occlusion_estimate=0.25, score=0.9)
    t.picking_pixel.u, t.picking_pixel.v = 32.0, 20.0
    t.point_camera_m.z = 0.45
    t.point_base_m.x, t.point_base_m.y, t.point_base_m.z = 0.6, 0.0, 0.5
    t.depth_strategy = "robust"
    t.fruit_radius_m = 0.035
    out["targets"] = targets

    cmd = arm_pb2.ArmCommand(command_id=11, type=arm_pb2.ARM_COMMAND_HARVEST, target_ttl_ns=10)
    _header(cmd, 6)
    cmd.target.CopyFrom(t)
    cmd.joint_position_rad.extend([0.0] * 7)
    out["arm_command"] = cmd

    reset = arm_pb2.ArmCommand(command_id=12, type=arm_pb2.ARM_COMMAND_RESET)
    _header(reset, 6)
    out["arm_reset"] = reset

    estop = arm_pb2.ArmCommand(command_id=13, type=arm_pb2.ARM_COMMAND_ESTOP)
    _header(estop, 6)
    out["arm_estop"] = estop

    res = arm_pb2.ArmResult(command_id=11, kind=arm_pb2.RESULT_FAILED, step="approach")
    _header(res, 7)
    res.failure = arm_pb2.FAILURE_UNREACHABLE
    res.detail = "target 1.2 m from the base"
    res.timings.add(step="pre_grasp", duration_s=1.5, planning_ms=0.2)
    out["arm_result"] = res

    state = arm_pb2.ArmState(mode=arm_pb2.ARM_MODE_BUSY, step="approach", command_id=11, queued=1)
    _header(state, 8)
    out["arm_state"] = state

    health = health_pb2.Health(service="perception", version="0.1.0", state=health_pb2.HEALTH_OK, uptime_s=3.0)
    _header(health, 9)
    health.streams.add(key="k", received=3, malformed=1).drop_reasons["superseded"] = 2
    health.info["model"] = "gda"
    out["health"] = health

    beat = health_pb2.Heartbeat(service="arm", period_s=0.05)
    _header(beat, 10)
    out["heartbeat"] = beat
    views = views_pb2.ViewDecision(trial=3, phase=views_pb2.VIEW_PHASE_DONE, reason="occluded", fused=True)
    _header(views, 11)
    views.expected_centre_base_m.x, views.expected_radius_m = 0.6, 0.035
    cand = views.candidates.add(yaw_deg=25.0, predicted_exposure=0.9, chosen=True)
    cand.camera_pose_base.position.x, cand.camera_pose_base.orientation.w = 0.3, 1.0
    views.candidates.add(pitch_deg=-40.0, predicted_exposure=0.2, refused="joint limit")
    taken = views.views.add(view=1, outcome="seen", score=0.8, occlusion_estimate=0.1, radius_m=0.034)
    taken.camera_pose_base.CopyFrom(cand.camera_pose_base)
    taken.centre_base_m.x = 0.601
    views.fused_centre_base_m.x, views.fused_radius_m, views.source_view = 0.6005, 0.0345, 1
    views.fused_views.extend([0, 1])
    out["views"] = views

    progress = harvester_pb2.HarvesterProgress(
        state=harvester_pb2.HARVESTER_STATE_PICKING, reason="least occluded fruit", run_id=5, picked=1, pending=1
    )
    _header(progress, 12)
    progress.mode, progress.fruits_per_minute, progress.scan_pose = harvester_pb2.HARVEST_MODE_TREE, 3.5, "home"
    fruit = progress.fruits.add(fruit_id=1, radius_m=0.035, occlusion_estimate=0.2, views=2)
    fruit.status, fruit.position_base_m.x = harvester_pb2.FRUIT_STATUS_PICKED, 0.6
    progress.fruits.add(fruit_id=2, status=harvester_pb2.FRUIT_STATUS_PENDING, occlusion_estimate=-1.0)
    progress.current.CopyFrom(progress.fruits[1])
    progress.picks.add(fruit_id=1, command_id=11, succeeded=True)
    out["harvester_progress"] = progress
    assert isinstance(out["rgbd"], camera_pb2.RgbdFrame)
    return out
