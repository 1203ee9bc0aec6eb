"""The whole chain (back-projection, hand-eye transform, pinocchio FK) against MuJoCo's own camera."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_bringup.localiser_eval import front_surface, mask_crop_of
from harvest_core.camera import PinholeCamera
from harvest_core.transforms import transform_points
from harvest_localiser.config import LocalisationConfig
from harvest_localiser.localise import localise_instance

pytest.importorskip("harvest_sim.scene")
mujoco = pytest.importorskip("mujoco")

pytestmark = pytest.mark.slow

# A configuration away from home, so that every joint contributes to the camera pose.
DQ = np.array([0.15, -0.10, 0.10, 0.05, -0.10, 0.10, 0.20])


@pytest.fixture(scope="module")
def moved_scene():
    from harvest_sim.depth import DepthNoiseConfig
    from harvest_sim.scene import HarvestScene

    scene = HarvestScene.from_seed(3, occlusion_levels=["zero"], depth_noise=DepthNoiseConfig(enabled=False))
    yield scene
    scene.close()


def chain_pose(kinematics, scene) -> np.ndarray:
    return kinematics.t_base_hand(scene.joint_positions()) @ LocalisationConfig().hand_eye.t_hand_camera


def test_fk_and_hand_eye_give_mujocos_camera_pose(kinematics, moved_scene) -> None:
    for dq in (np.zeros(7), DQ, -DQ):
        moved_scene.set_joint_targets(moved_scene.home_q + dq)
        moved_scene.step(300)
        mujoco.mj_forward(moved_scene.model, moved_scene.data)  # camera pose of the current qpos
        ours, theirs = chain_pose(kinematics, moved_scene), moved_scene.camera_pose_base()
        assert np.linalg.norm(ours[:3, 3] - theirs[:3, 3]) < 1e-3
        assert np.abs(ours[:3, :3] - theirs[:3, :3]).max() < 1e-6


def test_back_projected_depth_lands_on_the_surface_mujoco_ray_casts(kinematics, moved_scene) -> None:
    moved_scene.set_joint_targets(moved_scene.home_q + DQ)
    moved_scene.step(300)
    mujoco.mj_forward(moved_scene.model, moved_scene.data)
    _, depth, intr = moved_scene.render_rgbd()
    cam = PinholeCamera(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    t_base_camera = chain_pose(kinematics, moved_scene)
    t_mj = moved_scene.camera_pose_base()
    rng = np.random.default_rng(0)
    v, u = rng.integers(1, intr.height - 1, 400), rng.integers(1, intr.width - 1, 400)
    z = depth.astype(float) / 1000.0
    # Pixels on smooth surfaces: at a depth edge the rasteriser and the ray may see different objects.
    patch = np.stack([z[v + dv, u + du] for dv in (-1, 0, 1) for du in (-1, 0, 1)])
    smooth = (z[v, u] > 0) & (patch.min(0) > 0) & (np.ptp(patch, axis=0) < 0.02 * z[v, u])
    u, v = u[smooth], v[smooth]
    assert len(u) > 100
    p_base = transform_points(t_base_camera, cam.back_project(np.stack([u, v], -1).astype(float), z[v, u]))
    errors = []
    geom = np.zeros(1, np.int32)
    for i in range(len(u)):
        ray = t_mj[:3, :3] @ cam.back_project(np.array([u[i], v[i]], float), 1.0)
        ray /= np.linalg.norm(ray)
        dist = mujoco.mj_ray(moved_scene.model, moved_scene.data, t_mj[:3, 3], ray, None, 1, -1, geom)
        if dist > 0:
            errors.append(np.linalg.norm(t_mj[:3, 3] + dist * ray - p_base[i]))
    errors = np.array(errors) * 1e3
    assert len(errors) > 100
    # Millimetre depth quantisation alone allows up to ~0.6 mm here.
    assert np.median(errors) < 0.5 and np.percentile(errors, 99) < 1.0, np.percentile(errors, [50, 99, 100])


def test_an_unoccluded_fruit_is_localised_at_its_centre(kinematics, moved_scene) -> None:
    moved_scene.set_joint_targets(moved_scene.home_q)
    moved_scene.step(400)
    mujoco.mj_forward(moved_scene.model, moved_scene.data)
    moved_scene.apply_occlusion({0: "zero"})
    _, depth, intr = moved_scene.render_rgbd()
    gt = moved_scene.ground_truth()
    cam = PinholeCamera(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    t_base_camera = chain_pose(kinematics, moved_scene)
    fruit = gt.fruits[0]
    assert fruit.amodal_mask is not None and fruit.occlusion_ratio < 0.05
    cfg = LocalisationConfig()
    robust = localise_instance(mask_crop_of(fruit.amodal_mask), depth, cam, t_base_camera, cfg, strategy="robust")
    paper = localise_instance(mask_crop_of(fruit.amodal_mask), depth, cam, t_base_camera, cfg, strategy="paper")
    front = front_surface(fruit.position_base, fruit.quat_xyzw, fruit.radii_m, t_base_camera[:3, 3])
    # Citrus are ellipsoids, the robust model a sphere: a few millimetres of model error remain.
    assert np.linalg.norm(robust.centre_base - fruit.position_base) < 0.006
    assert np.linalg.norm(paper.front_base - front) < 0.015
