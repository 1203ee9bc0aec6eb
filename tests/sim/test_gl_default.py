"""Every MuJoCo entry point renders with no MUJOCO_GL / PYOPENGL_PLATFORM in the environment (headless EGL is
the package default): `harvest dataset` run directly used to die with "an OpenGL platform library has not been
loaded into this process"."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import subprocess_env

RENDER = """
from harvest_sim.scene import HarvestScene
with HarvestScene.from_seed(1) as scene:
    rgb, depth, _ = scene.render_rgbd()
print(rgb.shape, int(depth.max() > 0))
"""


def test_a_scene_renders_without_mujoco_gl_in_the_environment() -> None:
    env = subprocess_env()
    env.pop("MUJOCO_GL", None)
    env.pop("PYOPENGL_PLATFORM", None)
    out = subprocess.run([sys.executable, "-c", RENDER], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[0] == "(480, 640, 3) 1"


def test_an_explicit_platform_choice_is_kept() -> None:
    code = "import os, harvest_sim; print(os.environ['MUJOCO_GL'], os.environ['PYOPENGL_PLATFORM'])"
    env = {**subprocess_env(), "MUJOCO_GL": "osmesa"}
    env.pop("PYOPENGL_PLATFORM", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["osmesa", "osmesa"], out.stderr[-2000:]
