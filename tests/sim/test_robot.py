"""The MuJoCo Panda has the kinematics pinocchio loads from the same URDF (docs/conventions.md)."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_sim.kinematics import PAPER_TCP_ROTATION
from harvest_sim.robot import ARM_JOINTS, Q_MAX, Q_MIN, T_HAND_CAMERA, TCP_OFFSET_M, panda_urdf_path

pin = pytest.importorskip("pinocchio")


@pytest.fixture(scope="module")
def pin_model():
    model = pin.buildModelFromUrdf(str(panda_urdf_path()))
    return model, model.createData()


def _pin_hand(pin_model, q7: np.ndarray) -> np.ndarray:
    model, data = pin_model
    q = pin.neutral(model)
    for name, value in zip(ARM_JOINTS, q7, strict=True):
        jid = model.getJointId(name)
        q[model.joints[jid].idx_q] = value
    pin.framesForwardKinematics(model, data, q)
    return data.oMf[model.getFrameId("panda_hand")].homogeneous


def test_fk_matches_pinocchio(scene, pin_model):
    import mujoco

    rng = np.random.default_rng(0)
    m, d = scene.model, scene.data
    hand = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "panda_hand")
    saved = d.qpos.copy()
    try:
        for _ in range(20):
            q = rng.uniform(Q_MIN, Q_MAX)
            d.qpos[scene._arm_qadr] = q
            mujoco.mj_forward(m, d)  # kinematics + camera poses
            t_pin = _pin_hand(pin_model, q)
            assert np.linalg.norm(d.xpos[hand] - t_pin[:3, 3]) < 1e-6
            assert np.abs(d.xmat[hand].reshape(3, 3) - t_pin[:3, :3]).max() < 1e-6
            # TCP and camera follow the conventions' offsets from panda_hand.
            tcp = t_pin[:3, :3] @ [0, 0, TCP_OFFSET_M] + t_pin[:3, 3]
            assert np.linalg.norm(scene.tcp_pose_base()[:3, 3] - tcp) < 1e-6
            assert np.abs(scene.camera_pose_base() - t_pin @ T_HAND_CAMERA).max() < 1e-6
    finally:
        d.qpos[:] = saved
        mujoco.mj_forward(m, d)


def test_home_has_paper_orientation_and_sees_fruits(scene, pin_model):
    t = _pin_hand(pin_model, scene.home_q)
    assert np.abs(t[:3, :3] - PAPER_TCP_ROTATION).max() < 1e-5
    views = scene.measure_view()
    assert sum(v.amodal is not None for v in views) >= scene.n_fruits - 1


def test_servos_track_commanded_targets(scene):
    from harvest_sim.trajectory import JointTrajectory

    q_goal = scene.home_q + np.array([0.2, -0.1, 0.1, 0.15, -0.2, 0.1, 0.3])
    scene.set_trajectory(JointTrajectory.create([1.0], [q_goal]))
    scene.step(int(1.5 / scene.timestep_s))
    assert np.abs(scene.joint_positions() - q_goal).max() < 2e-3
    scene.set_trajectory(JointTrajectory.create([1.0], [scene.home_q]))
    scene.step(int(1.5 / scene.timestep_s))
    assert np.abs(scene.joint_positions() - scene.home_q).max() < 2e-3


def test_home_image_is_upright(scene):
    """At the paper orientation the eye-in-hand image has world up at the top (as the upright dataset views)."""
    t = scene.camera_pose_base()
    assert np.allclose(t[:3, 1], [0.0, 0.0, -1.0], atol=1e-3), "optical y (image down) must point down"
    assert np.allclose(t[:3, 2], [1.0, 0.0, 0.0], atol=1e-3), "optical z looks along the approach axis"


@pytest.mark.parametrize("seed", range(4))
def test_default_tree_hangs_all_its_fruits_in_view(seed):
    from harvest_sim.scene import HarvestScene

    scene = HarvestScene.from_seed(seed)
    try:
        assert scene.n_fruits == 6, "rejection sampling must fill the in-view, reachable fruit box"
        assert all(v.amodal is not None for v in scene.measure_view())
    finally:
        scene.close()


def test_trajectory_starts_at_the_senders_stamp(scene):
    """A trajectory that arrives late is followed from the sender's start time, not from its arrival: the
    robot tracks the same reference the arm monitors (tracking errors came from this delivery lag)."""
    from harvest_sim.trajectory import JointTrajectory

    scene.step(int(0.5 / scene.timestep_s))  # sim time past the lag below
    q0 = scene.joint_positions()
    traj = JointTrajectory.create([0.0, 1.0], [q0, q0 + 0.2])
    late = 0.3
    scene.set_trajectory(traj, start_time_s=scene.time_s - late)
    scene.step(1)
    expected, _ = traj.sample(late, q0)  # the servo target of the step just taken
    assert np.allclose(scene.data.ctrl[scene._arm_act], expected, atol=1e-9)
    # a start in the future (or from before a reset) falls back to "now"
    scene.set_trajectory(traj, start_time_s=scene.time_s + 5.0)
    scene.step(1)
    expected, _ = traj.sample(0.0, q0)
    assert np.allclose(scene.data.ctrl[scene._arm_act], expected, atol=1e-9)
