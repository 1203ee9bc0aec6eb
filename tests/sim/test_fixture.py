"""Fruits hang on low-resistance fixtures: they hold under their weight and small loads, release on a pull."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture()
def fresh_scene():
    from harvest_sim.scene import HarvestScene

    s = HarvestScene.from_seed(5)
    yield s
    s.close()


def _pull(scene, fruit: int, force_n: float, seconds: float) -> None:
    """Pull towards the robot, as a gripper does, until released or ``seconds`` elapse."""
    body = scene._fruit_body[fruit]
    scene.data.xfrc_applied[body, :3] = [-force_n, 0.0, 0.0]
    for _ in range(int(seconds / scene.timestep_s)):
        scene.step(1)
        if not scene.fruit_attached(fruit):
            break
    scene.data.xfrc_applied[body, :3] = 0.0


def test_fixture_holds_under_weight_and_small_pull(fresh_scene):
    start = fresh_scene.data.xpos[fresh_scene._fruit_body[0]].copy()
    fresh_scene.step(int(1.0 / fresh_scene.timestep_s))
    _pull(fresh_scene, 0, 2.0, 0.5)
    assert all(fresh_scene.fruit_attached(i) for i in range(fresh_scene.n_fruits))
    assert np.linalg.norm(fresh_scene.data.xpos[fresh_scene._fruit_body[0]] - start) < 0.005


def test_fixture_releases_when_pulled(fresh_scene):
    _pull(fresh_scene, 1, 15.0, 0.2)
    assert not fresh_scene.fruit_attached(1)
    assert all(fresh_scene.fruit_attached(i) for i in range(fresh_scene.n_fruits) if i != 1)
    z0 = fresh_scene.data.xpos[fresh_scene._fruit_body[1], 2]
    fresh_scene.step(int(0.15 / fresh_scene.timestep_s))
    assert fresh_scene.data.xpos[fresh_scene._fruit_body[1], 2] < z0 - 0.05  # a free fruit falls
    assert not fresh_scene.ground_truth(include_masks=False).fruits[1].attached


def test_gripper_closes_and_reports_width(fresh_scene):
    fresh_scene.set_gripper(0.02, speed_m_s=0.2, force_n=40.0)
    fresh_scene.step(int(0.8 / fresh_scene.timestep_s))
    assert abs(fresh_scene.gripper_width_m() - 0.02) < 0.003
    assert not fresh_scene.gripper_grasped()  # nothing between the fingers


def test_gripper_encloses_grasps_and_pulls_fruit_off_its_fixture(fresh_scene):
    """The paper's primitive in joint space: pre-grasp, approach along +x to the visible surface + 2 cm,
    close, retract."""
    from harvest_sim.kinematics import PAPER_TCP_ROTATION, solve_site_ik
    from harvest_sim.robot import Q_MAX, Q_MIN
    from harvest_sim.trajectory import JointTrajectory

    s = fresh_scene
    fruit = int(np.argmin([f.centre[0] for f in s.layout.fruits]))
    centre = s.layout.fruits[fruit].centre
    grasp = centre - [s.layout.fruits[fruit].radii[0] - 0.02, 0.0, 0.0]
    saved = s.data.qpos.copy()
    q_pre, e1 = solve_site_ik(
        s.model,
        s.data,
        "tcp",
        s._arm_qadr,
        s._arm_dadr,
        grasp - [0.12, 0, 0],
        PAPER_TCP_ROTATION,
        s.home_q,
        Q_MIN,
        Q_MAX,
    )
    q_grasp, e2 = solve_site_ik(
        s.model, s.data, "tcp", s._arm_qadr, s._arm_dadr, grasp, PAPER_TCP_ROTATION, q_pre, Q_MIN, Q_MAX
    )
    s.data.qpos[:] = saved
    assert max(e1, e2) < 1e-6
    for q, seconds in ((q_pre, 1.5), (q_grasp, 1.0)):
        s.set_trajectory(JointTrajectory.create([seconds - 0.3], [q]))
        s.step(int(seconds / s.timestep_s))
    assert s.fruit_attached(fruit)  # enclosing the fruit does not knock it off
    s.set_gripper(0.0, speed_m_s=0.1, force_n=40.0)
    s.step(int(1.0 / s.timestep_s))
    assert s.gripper_grasped() and 0.05 < s.gripper_width_m() < 0.095
    s.set_trajectory(JointTrajectory.create([0.8], [q_pre]))
    s.step(int(1.2 / s.timestep_s))
    assert not s.fruit_attached(fruit) and s.gripper_grasped()
    assert np.linalg.norm(s.data.xpos[s._fruit_body[fruit]] - s.tcp_pose_base()[:3, 3]) < 0.05


def test_released_fruit_dropped_over_basket_is_in_basket(fresh_scene):
    from harvest_sim.mjcf import BASKET_CENTRE

    s = fresh_scene
    _pull(s, 2, 15.0, 0.2)
    assert not s.fruit_attached(2) and not s.fruit_in_basket(2)
    adr = s.model.jnt_qposadr[s.model.body_jntadr[s._fruit_body[2]]]
    dof = s.model.jnt_dofadr[s.model.body_jntadr[s._fruit_body[2]]]
    s.data.qpos[adr : adr + 3] = [BASKET_CENTRE[0], BASKET_CENTRE[1], 0.4]
    s.data.qvel[dof : dof + 6] = 0.0
    s.step(int(1.0 / s.timestep_s))
    assert s.fruit_in_basket(2)
    assert s.ground_truth(include_masks=False).fruits[2].in_basket
