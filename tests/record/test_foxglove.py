"""Foxglove channels derived from harvest messages: images, calibration, mask outlines, picking points, TF."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from harvest.v1 import camera_pb2
from harvest_core.masks import decode_mask
from harvest_core.transforms import matrix_from_quat_xyzw, quat_xyzw_from_matrix
from harvest_record.foxglove import (
    FoxgloveDeriver,
    camera_calibration,
    compressed_image,
    mask_annotations,
    picking_annotations,
    rigid_transform,
    target_transforms,
)

from .conftest import make_frame, make_masks, make_targets


def _ns(ts) -> int:
    return ts.seconds * 1_000_000_000 + ts.nanos


def test_rgb8_frame_becomes_a_jpeg_of_the_same_image():
    frame = make_frame(1, 1_700_000_000_500_000_000, w=64, h=48)
    frame.rgb = np.full((48, 64, 3), (200, 40, 10), np.uint8).tobytes()  # flat colour: JPEG keeps it
    img = compressed_image(frame)
    assert img.format == "jpeg" and _ns(img.timestamp) == frame.header.stamp_ns
    assert img.frame_id == "wrist_optical"
    bgr = cv2.imdecode(np.frombuffer(img.data, np.uint8), cv2.IMREAD_COLOR)
    assert bgr.shape == (48, 64, 3)
    assert np.abs(bgr[..., ::-1].astype(int) - (200, 40, 10)).max() <= 6  # RGB order kept


def test_jpeg_and_png_frames_pass_through():
    jpeg = make_frame(2, 5, codec="jpeg")
    assert compressed_image(jpeg).data == jpeg.rgb and compressed_image(jpeg).format == "jpeg"
    png = make_frame(2, 5, codec="png")
    assert compressed_image(png).format == "png"


def test_calibration_from_intrinsics():
    cal = camera_calibration(make_frame(0, 7, w=64, h=48))
    assert (cal.width, cal.height) == (64, 48)
    assert list(cal.K) == [60.0, 0.0, 32.0, 0.0, 60.0, 24.0, 0.0, 0.0, 1.0]
    assert len(cal.P) == 12 and cal.P[0] == 60.0


def test_mask_outlines_trace_the_amodal_masks():
    msg = make_masks(3, 123, w=64, h=48, n=2)
    ann = mask_annotations(msg)
    assert len(ann.points) == 2 and len(ann.texts) == 2
    for inst, pa in zip(msg.instances, ann.points, strict=True):
        assert _ns(pa.timestamp) == 123
        mask = decode_mask(inst.amodal_mask, 48, 64)
        pts = np.array([[p.x, p.y] for p in pa.points])
        assert len(pts) >= 4
        # every outline vertex is a mask pixel on the mask's border
        assert mask[pts[:, 1].astype(int), pts[:, 0].astype(int)].all()
        eroded = cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        assert not eroded[pts[:, 1].astype(int), pts[:, 0].astype(int)].any()


def test_corrupt_mask_costs_only_its_outline():
    msg = make_masks(0, 1, n=2)
    msg.instances[0].amodal_mask.data = b"\x00"
    ann = mask_annotations(msg)
    assert len(ann.points) == 1


def test_picking_points_and_target_frames_recover_the_camera_pose():
    targets = make_targets(0, 99, n=3)
    ann = picking_annotations(targets)
    assert [(c.position.x, c.position.y) for c in ann.circles] == [(20.0, 24.0), (25.0, 24.0), (30.0, 24.0)]
    tfs = target_transforms(targets, camera_frame="wrist_optical")
    by_child = {t.child_frame_id: t for t in tfs.transforms}
    assert set(by_child) == {"target_0", "target_1", "target_2", "wrist_optical"}
    assert all(t.parent_frame_id == "panda_link0" for t in tfs.transforms)
    cam = by_child["wrist_optical"]
    assert (cam.translation.x, cam.translation.y, cam.translation.z) == pytest.approx((0.4, 0.1, 0.5), abs=1e-9)
    # the fixture's rotation is 90 degrees about z: q = (0, 0, sin 45, cos 45)
    q = (cam.rotation.x, cam.rotation.y, cam.rotation.z, cam.rotation.w)
    assert q == pytest.approx((0.0, 0.0, 2**-0.5, 2**-0.5), abs=1e-9)


def test_the_camera_frame_comes_from_the_targets_camera_pose_even_with_one_target():
    """The camera appeared only when three or more targets fixed it: never with the demo's one fruit."""
    one = make_targets(0, 1, n=1)
    p = one.camera_pose_base
    p.position.x, p.position.y, p.position.z = 0.29, 0.0, 0.665
    p.orientation.w = 1.0
    by_child = {t.child_frame_id: t for t in target_transforms(one).transforms}
    cam = by_child["wrist_optical"]
    assert (cam.translation.x, cam.translation.z, cam.rotation.w) == (0.29, 0.665, 1.0)


def test_camera_pose_is_not_guessed_from_too_few_or_inconsistent_targets():
    two = make_targets(0, 1, n=2)
    assert {t.child_frame_id for t in target_transforms(two).transforms} == {"target_0", "target_1"}
    bad = make_targets(0, 1, n=4)
    bad.targets[3].point_base_m.x += 0.05  # not a rigid image of the camera points
    assert "wrist_optical" not in {t.child_frame_id for t in target_transforms(bad).transforms}


@pytest.mark.parametrize("seed", range(5))
def test_kabsch_and_quaternion_on_random_poses(seed):
    rng = np.random.default_rng(seed)
    r, _ = cv2.Rodrigues(rng.normal(size=3))
    t = rng.normal(size=3)
    src = rng.normal(size=(6, 3))
    r_est, t_est, residual = rigid_transform(src, src @ r.T + t)
    assert residual < 1e-9
    np.testing.assert_allclose(r_est, r, atol=1e-9)
    np.testing.assert_allclose(matrix_from_quat_xyzw(quat_xyzw_from_matrix(r)), r, atol=1e-9)


def test_deriver_routes_by_stream_and_tracks_the_camera_frame():
    d = FoxgloveDeriver()
    frame = make_frame(0, 1)
    topics = [x.topic for x in d.derive("harvest/p/camera/wrist/rgbd", "rgbd", frame)]
    assert topics == [f"harvest/p/camera/wrist/rgbd/foxglove/{t}" for t in ("image", "calibration", "depth")]
    tf = d.derive("harvest/p/localiser/targets", "targets", make_targets(0, 1))[1].message
    assert "wrist_optical" in {t.child_frame_id for t in tf.transforms}
    assert d.derive("harvest/p/arm/state", "arm_state", camera_pb2.RgbdFrame()) == []
