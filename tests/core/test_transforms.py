from __future__ import annotations

import math

import numpy as np

from harvest_core.transforms import matrix_from_quat_wxyz, quat_wxyz_from_matrix, rpy_matrix, transform_from


def test_paper_orientation_points_the_approach_axis_along_base_x():
    r = rpy_matrix(-math.pi, -math.pi / 2, 0.0)
    assert np.allclose(r[:, 2], [1, 0, 0]) and np.allclose(r[:, 0], [0, 0, 1])


def test_quaternion_round_trip_including_half_turns():
    rng = np.random.default_rng(0)
    mats = [rpy_matrix(*rng.uniform(-math.pi, math.pi, 3)) for _ in range(200)]
    mats += [np.diag([1.0, -1.0, -1.0]), np.diag([-1.0, 1.0, -1.0]), np.diag([-1.0, -1.0, 1.0])]
    for m in mats:
        assert np.allclose(matrix_from_quat_wxyz(quat_wxyz_from_matrix(m)), m, atol=1e-12)


def test_transform_from_xyzw():
    t = transform_from((1.0, 2.0, 3.0), (0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)))  # Rz(90 deg)
    assert np.allclose(t @ [1.0, 0.0, 0.0, 1.0], [1.0, 3.0, 3.0, 1.0])


def test_set_pose_and_pose_matrix_round_trip_on_harvest_and_foxglove_poses():
    from foxglove_schemas_protobuf.Pose_pb2 import Pose as FoxglovePose

    from harvest.v1 import header_pb2
    from harvest_core.transforms import pose_matrix, rpy_matrix, set_pose

    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rpy_matrix(0.3, -1.2, 2.9), (0.5, -0.2, 0.7)
    for msg in (header_pb2.Pose(), FoxglovePose()):
        set_pose(msg, t)
        np.testing.assert_allclose(pose_matrix(msg), t, atol=1e-12)
