"""The transport-free localiser: joins, the chain to the base frame, ordering and every reject reason."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.v1 import joint_pb2, perception_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.masks import encode_mask
from harvest_core.robot import ARM_JOINTS
from harvest_core.transforms import transform_points
from harvest_localiser.config import LocaliserConfig
from harvest_localiser.errors import (
    BAD_JOINT_STATE,
    BAD_MASK,
    LOW_SCORE,
    NO_DEPTH,
    NO_FRAME,
    NO_JOINT_STATE,
    OUT_OF_WORKSPACE,
    Rejected,
)
from harvest_localiser.pipeline import LocaliserPipeline

from .synthetic import CAM, sphere_scene

HOME_Q = np.array([0.0, -1.1373, 0.0, -2.9926, 0.0, 3.4261, 0.7853])  # the sim's home: camera looks along +x
MS = 1_000_000
STAMP = 1_000 * MS


def frame_msg(depth_mm: np.ndarray, seq: int = 7, stamp_ns: int = STAMP):
    intr = intrinsics_msg(CAM.width, CAM.height, CAM.fx, CAM.fy, CAM.cx, CAM.cy)
    rgb = np.zeros((CAM.height, CAM.width, 3), np.uint8)
    return encode_rgbd(rgb, depth_mm, intr, stamp_ns, seq, "panda0", "wrist")


def joint_msg(q: np.ndarray, stamp_ns: int) -> joint_pb2.JointState:
    js = joint_pb2.JointState(names=[*ARM_JOINTS, "panda_finger_joint1"], position_rad=[*q, 0.03])
    js.header.stamp_ns = stamp_ns
    return js


def masks_msg(masks: list[np.ndarray], scores: list[float] | None = None, seq: int = 7, stamp_ns: int = STAMP):
    msg = perception_pb2.InstanceMasks(camera_id="wrist", image_width=CAM.width, image_height=CAM.height)
    msg.header.seq, msg.header.stamp_ns = seq, stamp_ns
    for i, m in enumerate(masks):
        inst = msg.instances.add(instance_id=i, score=(scores or [0.9] * len(masks))[i], occlusion_ratio=-1.0)
        inst.amodal_mask.CopyFrom(encode_mask(m))
    return msg


@pytest.fixture
def pipeline(kinematics) -> LocaliserPipeline:
    return LocaliserPipeline(LocaliserConfig(pending_timeout_s=0.2), kinematics)


def feed_joints(p: LocaliserPipeline, q: np.ndarray = HOME_Q) -> None:
    for dt in (-10, 0, 10):
        p.add_joint_state(joint_msg(q, STAMP + dt * MS))


def t_base_camera(kinematics, q=HOME_Q) -> np.ndarray:
    return kinematics.t_base_hand(q) @ LocaliserConfig().localisation.hand_eye.t_hand_camera


def test_a_fruit_is_localised_in_the_base_frame(pipeline, kinematics) -> None:
    s = sphere_scene(noise_mm=0.5)
    pipeline.add_frame(frame_msg(s.depth_mm))
    feed_joints(pipeline)
    [out] = pipeline.submit(masks_msg([s.amodal]), now=0.0)
    assert out.dropped is None and not out.rejects
    [t] = out.message.targets
    expected = transform_points(t_base_camera(kinematics), s.centre)
    got = np.array([t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z])
    assert np.linalg.norm(got - expected) < 0.002
    # the published picking point is the front surface: the centre moved one radius back along the ray
    centre = np.asarray(s.centre, float)
    front = transform_points(t_base_camera(kinematics), centre - s.radius * centre / np.linalg.norm(centre))
    got_front = np.array([t.point_base_m.x, t.point_base_m.y, t.point_base_m.z])
    assert np.linalg.norm(got_front - front) < 0.002
    assert t.depth_strategy == "robust" and t.fruit_radius_m == pytest.approx(s.radius, abs=0.001)
    assert out.message.header.frame_id == "panda_link0" and out.message.header.stamp_ns == STAMP
    assert out.message.ttl_ns == 2_000_000_000
    assert 0.8 < t.quality <= 1.0
    # the camera pose the targets were computed with travels with them (Foxglove draws the camera from it)
    from harvest_core.transforms import matrix_from_quat_xyzw

    pose = out.message.camera_pose_base
    o = pose.orientation
    t_bc = t_base_camera(kinematics)
    assert np.allclose([pose.position.x, pose.position.y, pose.position.z], t_bc[:3, 3], atol=1e-9)
    assert np.allclose(matrix_from_quat_xyzw((o.x, o.y, o.z, o.w)), t_bc[:3, :3], atol=1e-9)


def test_the_joint_state_is_interpolated_at_the_capture_stamp(pipeline, kinematics) -> None:
    s = sphere_scene()
    pipeline.add_frame(frame_msg(s.depth_mm))
    dq = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.2])
    pipeline.add_joint_state(joint_msg(HOME_Q - dq, STAMP - 10 * MS))
    pipeline.add_joint_state(joint_msg(HOME_Q + dq, STAMP + 10 * MS))
    [out] = pipeline.submit(masks_msg([s.amodal]), now=0.0)
    got = out.message.targets[0].centre_base_m
    expected = transform_points(t_base_camera(kinematics, HOME_Q), s.centre)  # the midpoint is HOME_Q
    assert np.linalg.norm([got.x - expected[0], got.y - expected[1], got.z - expected[2]]) < 0.002


def test_targets_are_ordered_by_harvest_priority(pipeline) -> None:
    near = sphere_scene(centre=(-0.08, 0.0, 0.40))
    far = sphere_scene(centre=(0.10, 0.02, 0.60))
    depth = np.minimum(np.where(near.amodal, near.depth_mm, 65535), np.where(far.amodal, far.depth_mm, 65535))
    depth[depth == 65535] = 1600
    pipeline.add_frame(frame_msg(depth.astype(np.uint16)))
    feed_joints(pipeline)
    [out] = pipeline.submit(masks_msg([far.amodal, near.amodal], scores=[0.9, 0.9]), now=0.0)
    assert [t.instance_id for t in out.message.targets] == [1, 0]  # same quality: the nearer first
    [out] = pipeline.submit(masks_msg([far.amodal, near.amodal], scores=[0.95, 0.5]), now=0.0)
    assert [t.instance_id for t in out.message.targets] == [0, 1]  # the better detection first


def test_masks_without_their_frame_are_counted_no_frame(pipeline) -> None:
    s = sphere_scene()
    feed_joints(pipeline)
    pipeline.add_frame(frame_msg(s.depth_mm, seq=8, stamp_ns=STAMP + 33 * MS))
    [out] = pipeline.submit(masks_msg([s.amodal, s.amodal]), now=0.0)  # seq 7 was missed (older than seq 8)
    assert out.dropped == NO_FRAME and out.rejects[NO_FRAME] == 2 and out.message is None


def test_masks_wait_for_a_late_frame_then_give_up(pipeline) -> None:
    s = sphere_scene()
    feed_joints(pipeline)
    assert pipeline.submit(masks_msg([s.amodal]), now=0.0) == []
    assert pipeline.pending == 1
    pipeline.add_frame(frame_msg(s.depth_mm))
    [out] = pipeline.poll(now=0.05)
    assert out.message is not None and len(out.message.targets) == 1
    assert pipeline.submit(masks_msg([s.amodal], seq=9, stamp_ns=STAMP + 66 * MS), now=1.0) == []
    [out] = pipeline.poll(now=1.3)
    assert out.dropped == NO_FRAME


def test_no_joint_state_inside_the_window(pipeline) -> None:
    s = sphere_scene()
    pipeline.add_frame(frame_msg(s.depth_mm))
    pipeline.add_joint_state(joint_msg(HOME_Q, STAMP - 500 * MS))
    pipeline.add_joint_state(joint_msg(HOME_Q, STAMP + 500 * MS))
    [out] = pipeline.submit(masks_msg([s.amodal]), now=0.0)
    assert out.dropped == NO_JOINT_STATE


def test_a_joint_state_without_the_arm_joints_is_rejected(pipeline) -> None:
    js = joint_pb2.JointState(names=["panda_joint1"], position_rad=[0.0])
    with pytest.raises(Rejected) as exc:
        pipeline.add_joint_state(js)
    assert exc.value.reason == BAD_JOINT_STATE


def test_per_instance_rejects_are_counted_with_their_reason(pipeline) -> None:
    s = sphere_scene()
    depth = s.depth_mm.copy()
    hole = sphere_scene(centre=(-0.15, 0.0, 0.5))
    depth[hole.amodal] = 0  # a fruit with no depth at all
    far = sphere_scene(centre=(0.0, 0.05, 2.5), radius=0.05)  # 2.8 m ahead of the base: outside the workspace
    depth[far.amodal] = far.depth_mm[far.amodal]
    pipeline.add_frame(frame_msg(depth))
    feed_joints(pipeline)
    msg = masks_msg([s.amodal, hole.amodal, far.amodal, s.amodal], scores=[0.9, 0.9, 0.9, 0.1])
    bad = msg.instances.add(instance_id=9, score=0.9)
    bad.amodal_mask.CopyFrom(encode_mask(s.amodal))
    bad.amodal_mask.x = 600  # the crop now runs off the frame
    [out] = pipeline.submit(msg, now=0.0)
    assert [t.instance_id for t in out.message.targets] == [0]
    assert out.rejects == {NO_DEPTH: 1, OUT_OF_WORKSPACE: 1, LOW_SCORE: 1, BAD_MASK: 1}


def test_paper_strategy_is_selectable(kinematics) -> None:
    from harvest_core.config import load_config

    cfg = load_config(LocaliserConfig, "localiser", overrides=["localisation.depth_strategy=paper"])
    p = LocaliserPipeline(cfg, kinematics)
    s = sphere_scene()
    p.add_frame(frame_msg(s.depth_mm))
    feed_joints(p)
    [out] = p.submit(masks_msg([s.amodal]), now=0.0)
    t = out.message.targets[0]
    assert t.depth_strategy == "paper"
    assert (
        np.linalg.norm(
            [t.point_camera_m.x - s.front[0], t.point_camera_m.y - s.front[1], t.point_camera_m.z - s.front[2]]
        )
        < 0.002
    )
