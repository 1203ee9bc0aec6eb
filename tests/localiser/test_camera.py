"""Projection and back-projection (paper eq. 13) are inverse to each other."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.v1 import camera_pb2
from harvest_core.camera import CameraModelError, PinholeCamera
from harvest_core.frames import intrinsics_msg
from harvest_core.transforms import transform_points


@pytest.fixture
def points() -> np.ndarray:
    rng = np.random.default_rng(3)
    return np.column_stack([rng.uniform(-0.3, 0.3, 500), rng.uniform(-0.2, 0.2, 500), rng.uniform(0.2, 2.5, 500)])


def test_project_then_back_project_is_the_identity(points: np.ndarray) -> None:
    cam = PinholeCamera(640, 480, 502.6, 498.1, 321.2, 238.7)
    uv = cam.project(points)
    assert np.abs(cam.back_project(uv, points[:, 2]) - points).max() < 1e-9
    again = cam.project(cam.back_project(uv, points[:, 2]))
    assert np.abs(again - uv).max() < 1e-9


def test_identity_holds_with_plumb_bob_distortion(points: np.ndarray) -> None:
    cam = PinholeCamera(640, 480, 615.0, 615.0, 322.0, 241.0, (0.08, -0.18, 0.001, -0.0015, 0.05))
    uv = cam.project(points)
    assert np.abs(cam.back_project(uv, points[:, 2]) - points).max() < 1e-9
    # and the distortion really acts (a distortion-free model puts the pixels elsewhere)
    plain = PinholeCamera(640, 480, 615.0, 615.0, 322.0, 241.0)
    assert np.abs(plain.project(points) - uv).max() > 1.0


def test_principal_point_back_projects_onto_the_optical_axis() -> None:
    cam = PinholeCamera(640, 480, 500.0, 500.0, 319.5, 239.5)
    assert cam.back_project(np.array([319.5, 239.5]), 0.7) == pytest.approx([0.0, 0.0, 0.7], abs=1e-15)
    assert cam.rays(np.array([319.5, 239.5])) == pytest.approx([0.0, 0.0, 1.0])


def test_from_msg_reads_the_frame_intrinsics() -> None:
    cam = PinholeCamera.from_msg(intrinsics_msg(640, 480, 600.0, 601.0, 320.0, 240.0, [0.1, 0.0, 0.0, 0.0, 0.0]))
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.distortion) == (600.0, 601.0, 320.0, 240.0, (0.1, 0.0, 0.0, 0.0, 0.0))
    with pytest.raises(CameraModelError, match="fx"):
        PinholeCamera.from_msg(camera_pb2.CameraIntrinsics(width=640, height=480, fx=0.0, fy=1.0))


def test_transform_points_applies_rotation_then_translation() -> None:
    t = np.eye(4)
    t[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    t[:3, 3] = [1.0, 2.0, 3.0]
    assert transform_points(t, np.array([1.0, 0.0, 0.0])) == pytest.approx([1.0, 3.0, 3.0])
