"""Foxglove 3D channels: link transforms by forward kinematics, the mesh-less arm and its URDF, fruit markers,
the simulator's true fruits, depth, translucent masks, and the JSON channel in a recording."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from harvest.v1 import sim_pb2
from harvest_core.frames import decode_depth
from harvest_core.joints import joint_state_msg
from harvest_core.robot import HOME_SEED_RAD, T_HAND_CAMERA, PandaModel
from harvest_core.robot_links import PandaLinkTree, rpy_from_matrix
from harvest_core.transforms import rpy_matrix, transform_from
from harvest_record import reader
from harvest_record.foxglove import DeriverOptions, FoxgloveDeriver, mask_annotations
from harvest_record.foxglove_scene import (
    FRUIT_STATUS_COLORS,
    LEVEL_COLORS,
    TRUTH_COLOR,
    RobotView,
    depth_image,
    harvester_scene,
    targets_scene,
    truth_scene,
    views_scene,
)
from harvest_record.writer import RecordingWriter

from .conftest import make_frame, make_masks, make_targets

pytest.importorskip("pinocchio")

Q = np.array([0.3, -0.5, 0.2, -2.0, 0.1, 1.9, 0.6])


def _t(tf) -> np.ndarray:
    r, p = tf.rotation, tf.translation
    return transform_from((p.x, p.y, p.z), (r.x, r.y, r.z, r.w))


def _chain(transforms, frame: str, root: str = "panda_link0") -> np.ndarray:
    """Compose the published tree from ``root`` down to ``frame``."""
    parent = {t.child_frame_id: t for t in transforms}
    out = np.eye(4)
    while frame != root:
        tf = parent[frame]
        out = _t(tf) @ out
        frame = tf.parent_frame_id
    return out


@pytest.fixture(scope="module")
def view() -> RobotView:
    return RobotView(T_HAND_CAMERA, "wrist_optical")


def test_link_transforms_compose_to_the_arms_own_forward_kinematics(view):
    js = joint_state_msg(Q, np.zeros(7), 123, 1, "panda0", gripper_width_m=0.06)
    tfs = view.transforms(js).transforms
    children = {t.child_frame_id for t in tfs}
    assert {f"panda_link{i}" for i in range(1, 9)} | {"panda_hand", "panda_leftfinger", "panda_rightfinger"} <= children
    assert all(t.timestamp.nanos == 123 for t in tfs)
    model = PandaModel()  # the arm's reduced model: an independent FK path
    np.testing.assert_allclose(_chain(tfs, "panda_hand"), model.frame_pose(Q, "panda_hand"), atol=1e-9)
    np.testing.assert_allclose(
        _chain(tfs, "wrist_optical"), model.frame_pose(Q, "panda_hand") @ T_HAND_CAMERA, atol=1e-9
    )
    fingers = _chain(tfs, "panda_leftfinger")[:3, 3] - _chain(tfs, "panda_rightfinger")[:3, 3]
    assert np.linalg.norm(fingers) == pytest.approx(0.06, abs=1e-9)  # each finger at half the opening


def test_joint_names_order_the_positions(view):
    names = [f"panda_joint{i}" for i in (7, 6, 5, 4, 3, 2, 1)]
    shuffled = joint_state_msg(Q[::-1], np.zeros(7), 5, 1, "panda0", names=names)
    a = _chain(view.transforms(shuffled).transforms, "panda_hand")
    b = _chain(view.transforms(joint_state_msg(Q, np.zeros(7), 5, 1, "panda0")).transforms, "panda_hand")
    np.testing.assert_allclose(a, b, atol=1e-12)


def test_arm_drawing_is_locked_to_link_frames(view):
    scene = view.model_scene(7)
    tree = view.tree
    frames = {e.frame_id for e in scene.entities}
    assert frames <= set(tree.links) | {"wrist_optical"}
    assert {"panda_link0", "panda_link4", "panda_hand", "wrist_optical"} <= frames
    assert all(e.frame_locked for e in scene.entities)
    n = sum(len(e.cylinders) + len(e.spheres) + len(e.cubes) for e in scene.entities)
    assert n == len(tree.shapes()) + 1  # + the camera body


def test_meshless_urdf_has_the_same_kinematics_and_no_meshes(view, tmp_path):
    urdf = view.description()
    assert urdf.schema_name == "std_msgs/String"
    text = json.loads(urdf.encode())["data"]
    root = ET.fromstring(text)
    assert root.find(".//mesh") is None and root.find(".//collision") is None
    assert root.find(".//cylinder") is not None and root.find(".//box") is not None
    path = tmp_path / "meshless.urdf"
    path.write_text(text)
    a, b = PandaLinkTree(path), view.tree
    assert a.parent == b.parent
    for name, pose in a.link_poses(Q, 0.05).items():
        np.testing.assert_allclose(pose, b.link_poses(Q, 0.05)[name], atol=1e-12)


@pytest.mark.parametrize("rpy", [(0.1, -0.4, 2.0), (-np.pi, -np.pi / 2, 0.0), (0.0, 0.0, -1.5708)])
def test_urdf_rpy_inverts_the_rotation(rpy):
    r = rpy_matrix(*rpy)
    np.testing.assert_allclose(rpy_matrix(*rpy_from_matrix(r)), r, atol=1e-9)


def test_targets_scene_spheres_points_and_approach_axes():
    targets = make_targets(0, 10, n=3)
    for k, occ in enumerate((0.0, 0.35, 0.8)):
        t = targets.targets[k]
        t.occlusion_estimate, t.fruit_radius_m = occ, 0.03 + 0.01 * k
        t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z = (
            t.point_base_m.x + t.fruit_radius_m, t.point_base_m.y, t.point_base_m.z,
        )  # fmt: skip
    axis = (1.0, 0.0, 0.0)
    scene = targets_scene(targets, axis)
    assert [d.type for d in scene.deletions] == [1]  # ALL: the previous targets go
    assert len(scene.entities) == 3
    for t, ent, level in zip(targets.targets, scene.entities, (1, 3, 4), strict=True):
        assert ent.frame_id == "panda_link0" and ent.lifetime.ToNanoseconds() == targets.ttl_ns
        fruit, pick = ent.spheres
        assert (fruit.pose.position.x, fruit.size.x) == pytest.approx((t.centre_base_m.x, 2 * t.fruit_radius_m))
        assert (pick.pose.position.x, pick.pose.position.y) == pytest.approx((t.point_base_m.x, t.point_base_m.y))
        assert (fruit.color.r, fruit.color.g, fruit.color.b) == pytest.approx(LEVEL_COLORS[level])
        [arrow] = ent.arrows
        tip = arrow.pose.position.x + arrow.shaft_length + arrow.head_length
        assert tip == pytest.approx(t.point_base_m.x)  # the arrow ends at the picking point, along +x here
        assert (arrow.pose.position.y, arrow.pose.position.z) == pytest.approx((t.point_base_m.y, t.point_base_m.z))


def test_truth_scene_draws_every_fruit_in_the_truth_colour():
    gt = sim_pb2.GroundTruth()
    gt.header.stamp_ns, gt.header.frame_id = 99, "panda_link0"
    for i in range(3):
        f = gt.fruits.add(fruit_id=i, attached=i != 1)
        f.pose_base.position.x, f.pose_base.orientation.w = 0.5 + 0.1 * i, 1.0
        f.radii_m.x = f.radii_m.y = f.radii_m.z = 0.035
    scene = truth_scene(gt)
    assert [e.id for e in scene.entities] == ["truth/0", "truth/1", "truth/2"]
    for i, e in enumerate(scene.entities):
        [s] = e.spheres
        assert s.pose.position.x == pytest.approx(0.5 + 0.1 * i) and s.size.x == pytest.approx(0.07)
        assert (s.color.r, s.color.g, s.color.b, s.color.a) == pytest.approx(TRUTH_COLOR)


def test_depth_is_16uc1_millimetres():
    frame = make_frame(3, 5, w=40, h=30)
    img = depth_image(frame)
    assert (img.encoding, img.width, img.height, img.step) == ("16UC1", 40, 30, 80)
    np.testing.assert_array_equal(np.frombuffer(img.data, "<u2").reshape(30, 40), decode_depth(frame))


def test_masks_are_filled_translucently():
    ann = mask_annotations(make_masks(0, 1, n=2))
    assert all(0.0 < p.fill_color.a < 1.0 and p.outline_color.a == 1.0 for p in ann.points)


def test_deriver_link_tree_owns_the_camera_and_statics_repeat_each_period():
    d = FoxgloveDeriver(DeriverOptions(static_period_ns=1_000_000_000))
    key = "harvest/p/arm/joint_state"
    topics = [x.topic for x in d.derive(key, "joint_state", joint_state_msg(Q, np.zeros(7), 10, 0, "p"))]
    assert topics == [f"{key}/foxglove/{t}" for t in ("tf", "robot", "robot_description")]
    later = [x.topic for x in d.derive(key, "joint_state", joint_state_msg(Q, np.zeros(7), 500_000_010, 1, "p"))]
    assert later == [f"{key}/foxglove/tf"]
    again = d.derive(key, "joint_state", joint_state_msg(Q, np.zeros(7), 1_000_000_010, 2, "p"))
    assert len(again) == 3
    one = make_targets(0, 1, n=1)
    one.camera_pose_base.orientation.w = 1.0
    tf = d.derive("harvest/p/localiser/targets", "targets", one)[1].message
    assert {t.child_frame_id for t in tf.transforms} == {"target_0"}  # the camera comes from the link tree


def test_deriver_without_robot_keeps_the_targets_camera():
    d = FoxgloveDeriver(DeriverOptions(robot=False))
    assert d.derive("harvest/p/arm/joint_state", "joint_state", joint_state_msg(Q, np.zeros(7), 1, 0, "p")) == []
    one = make_targets(0, 1, n=1)
    one.camera_pose_base.orientation.w = 1.0
    tf = d.derive("harvest/p/localiser/targets", "targets", one)[1].message
    assert "wrist_optical" in {t.child_frame_id for t in tf.transforms}


def test_json_channel_round_trips_through_a_recording(view, tmp_path):
    path = tmp_path / "urdf.mcap"
    with RecordingWriter(path) as w:
        w.write_derived("harvest/p/arm/joint_state/foxglove/robot_description", view.description(), 5)
        w.write_derived("harvest/p/arm/joint_state/foxglove/robot", view.model_scene(5), 5)
    msgs = {m.topic: m for m in reader.iter_messages(path)}
    urdf = msgs["harvest/p/arm/joint_state/foxglove/robot_description"]
    assert urdf.schema_name == "std_msgs/String"
    assert json.loads(urdf.data)["data"].startswith("<robot")
    assert msgs["harvest/p/arm/joint_state/foxglove/robot"].schema_name == "foxglove.SceneUpdate"


def test_home_pose_camera_looks_along_base_x(view):
    """At the paper's home pose the optical axis (camera z) points forward, along base +x (docs/conventions.md)."""
    tfs = view.transforms(joint_state_msg(HOME_SEED_RAD, np.zeros(7), 1, 0, "p")).transforms
    z = _chain(tfs, "wrist_optical")[:3, 2]
    assert z[0] > 0.99


def _decision(phase: int, fused: bool):
    from harvest.v1 import views_pb2

    msg = views_pb2.ViewDecision(trial=7, phase=phase, reason="occluded", expected_radius_m=0.035, fused=fused)
    msg.header.stamp_ns, msg.header.frame_id = 2_000_000_000, "panda_link0"
    msg.expected_centre_base_m.x, msg.expected_centre_base_m.z = 0.7, 0.5
    for k, (exposure, refused) in enumerate([(0.95, ""), (0.2, ""), (0.9, "IK: unreachable")]):
        c = msg.candidates.add(predicted_exposure=exposure, refused=refused, chosen=k == 0)
        c.camera_pose_base.position.x, c.camera_pose_base.position.y = 0.4, 0.1 * k
        c.camera_pose_base.position.z, c.camera_pose_base.orientation.w = 0.6, 1.0
    v0 = msg.views.add(view=0, outcome="seen", occlusion_estimate=0.66, true_occlusion=0.64, radius_m=0.035)
    v0.camera_pose_base.position.x, v0.camera_pose_base.position.z, v0.camera_pose_base.orientation.w = 0.4, 0.62, 1
    v0.centre_base_m.x, v0.centre_base_m.z = 0.7, 0.5
    if phase == views_pb2.VIEW_PHASE_DONE:
        v1 = msg.views.add(view=1, outcome="seen", occlusion_estimate=0.02, radius_m=0.034, true_occlusion=-1.0)
        v1.camera_pose_base.CopyFrom(msg.candidates[0].camera_pose_base)
        v1.centre_base_m.x, v1.centre_base_m.z = 0.701, 0.5
        msg.views.add(view=2, outcome="move_failed")  # no pose: nothing drawn for it
        msg.source_view = 1
        if fused:
            msg.fused_centre_base_m.x, msg.fused_centre_base_m.z, msg.fused_radius_m = 0.7008, 0.5, 0.0342
            msg.fused_views.extend([0, 1])
    return msg


def test_views_scene_draws_candidates_by_exposure_views_and_the_fused_fruit():
    from harvest.v1 import views_pb2
    from harvest_record.foxglove_scene import EXPECTED_FRUIT_COLOR, FUSED_FRUIT_COLOR, REFUSED_VIEW_COLOR

    planned = views_scene(_decision(views_pb2.VIEW_PHASE_PLANNED, False))
    [ent] = planned.entities
    assert ent.id == "views/7" and ent.frame_id == "panda_link0"
    assert len(ent.arrows) == 3 and len(ent.spheres) == 1 and len(ent.lines) == 1
    (e_good, e_poor, e_refused) = ent.arrows
    assert e_good.color.g > e_poor.color.g and e_good.color.r < e_poor.color.r, "greener where more is exposed"
    assert e_good.shaft_diameter > e_poor.shaft_diameter, "the chosen view is drawn thicker"
    assert (e_refused.color.r, e_refused.color.a) == pytest.approx((REFUSED_VIEW_COLOR[0], REFUSED_VIEW_COLOR[3]))
    assert ent.spheres[0].color.a == pytest.approx(EXPECTED_FRUIT_COLOR[3])
    # each arrow starts at its camera and points at the expected fruit (Foxglove arrows point along pose +x)
    p = e_good.pose
    rot = transform_from((0, 0, 0), (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w))[:3, :3]
    to_fruit = np.array([0.7, 0.0, 0.5]) - np.array([p.position.x, p.position.y, p.position.z])
    assert rot[:, 0] @ to_fruit / np.linalg.norm(to_fruit) == pytest.approx(1.0)
    assert any("planned" in t.text and "1 of 3 views chosen" in t.text for t in ent.texts)
    done = views_scene(_decision(views_pb2.VIEW_PHASE_DONE, True))
    [ent] = done.entities
    assert ent.id == "views/7", "the done message replaces the planned one"
    assert len(ent.lines) == 2, "one line of sight per view with a pose"
    fused = [s for s in ent.spheres if s.color.a == pytest.approx(FUSED_FRUIT_COLOR[3])]
    assert len(fused) == 1 and fused[0].size.x == pytest.approx(2 * 0.0342)
    texts = [t.text for t in ent.texts]
    assert "view 0: occ 0.66 (sim 0.64)" in texts and "view 1: occ 0.02" in texts
    assert any("target from view 1, fused [0, 1]" in t for t in texts)
    nothing = views_scene(_decision(views_pb2.VIEW_PHASE_DONE, False))
    assert any("no view saw the fruit" in t.text for t in nothing.entities[0].texts)
    # the deriver routes experiment/views to a scene channel
    d = FoxgloveDeriver(DeriverOptions(robot=False))
    [out] = d.derive("harvest/panda0/experiment/views", "views", _decision(views_pb2.VIEW_PHASE_DONE, True))
    assert out.topic == "harvest/panda0/experiment/views/foxglove/scene"


def _progress():
    from harvest.v1 import arm_pb2
    from harvest.v1 import harvester_pb2 as H

    msg = H.HarvesterProgress(state=H.HARVESTER_STATE_PICKING, reason="picking fruit 2", run_id=4, picked=1,
                              failed=1, pending=1, skipped=1, fruits_per_minute=3.5)  # fmt: skip
    msg.header.stamp_ns, msg.header.frame_id = 2_000_000_000, "panda_link0"
    for i, (status, xyz) in enumerate(
        [(H.FRUIT_STATUS_PICKED, (0.5, 0.0, 0.6)), (H.FRUIT_STATUS_PENDING, (0.55, 0.1, 0.65)),
         (H.FRUIT_STATUS_FAILED, (0.5, -0.1, 0.7)), (H.FRUIT_STATUS_SKIPPED, (0.6, 0.05, 0.5))], start=1
    ):  # fmt: skip
        f = msg.fruits.add(fruit_id=i, radius_m=0.03 if i != 4 else 0.0, occlusion_estimate=0.2, views=2, status=status)
        f.position_base_m.x, f.position_base_m.y, f.position_base_m.z = xyz
        if status == H.FRUIT_STATUS_FAILED:
            f.failure = arm_pb2.FAILURE_GRIPPER
        if status == H.FRUIT_STATUS_SKIPPED:
            f.detail = "not seen again"
    msg.current.CopyFrom(msg.fruits[1])
    return msg


def test_harvester_scene_draws_the_fruit_map_by_status_the_current_fruit_and_the_counts(tmp_path):
    from harvest.v1 import harvester_pb2 as H

    scene = harvester_scene(_progress())
    [ent] = scene.entities
    assert ent.id == "harvester/map" and ent.frame_id == "panda_link0"  # each message replaces the map
    assert ent.timestamp.seconds == 2 and {m.key: m.value for m in ent.metadata}["state"] == "picking"
    fruits, ring = ent.spheres[:4], ent.spheres[4]
    for sphere, status in zip(fruits, (H.FRUIT_STATUS_PICKED, H.FRUIT_STATUS_PENDING, H.FRUIT_STATUS_FAILED,
                                       H.FRUIT_STATUS_SKIPPED), strict=True):  # fmt: skip
        want = FRUIT_STATUS_COLORS[status]
        assert (sphere.color.r, sphere.color.g, sphere.color.b) == pytest.approx(want[:3])
    assert fruits[0].size.x == pytest.approx(0.06) and fruits[3].size.x == pytest.approx(0.07)  # unknown: default
    assert (ring.pose.position.x, ring.pose.position.y) == pytest.approx((0.55, 0.1)) and ring.size.x > 0.06
    texts = [t.text for t in ent.texts]
    assert "#1 picked, 2 views, occ 0.20" in texts and "#3 failed (gripper), 2 views, occ 0.20" in texts
    assert "#4 skipped (not seen again), 2 views, occ 0.20" in texts
    assert any("harvester picking (picking fruit 2): picked 1, failed 1, pending 1, skipped 1, 3.50 fruits/min" in t
               for t in texts)  # fmt: skip
    # a progress with no fruit yet (idle): only the title
    empty = harvester_scene(H.HarvesterProgress(state=H.HARVESTER_STATE_IDLE, reason="started"))
    assert not empty.entities[0].spheres and "harvester idle (started)" in empty.entities[0].texts[0].text
    # the deriver routes harvester/progress to a scene channel, and it goes into a recording as one
    d = FoxgloveDeriver(DeriverOptions(robot=False))
    [out] = d.derive("harvest/panda0/harvester/progress", "harvester_progress", _progress())
    assert out.topic == "harvest/panda0/harvester/progress/foxglove/scene"
    with RecordingWriter(tmp_path / "h.mcap") as w:
        w.write_derived(out.topic, out.message, out.publish_time_ns)
    [m] = [m for m in reader.iter_messages(tmp_path / "h.mcap") if m.topic == out.topic]
    assert m.schema_name == "foxglove.SceneUpdate"
