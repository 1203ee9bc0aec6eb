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
