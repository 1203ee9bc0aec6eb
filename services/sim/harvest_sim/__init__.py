"""MuJoCo simulator of the Amodal Harvest cell and the synthetic amodal citrus dataset.

Pure modules (no Zenoh): ``tree`` (procedural tree layout), ``mjcf`` (scene XML), ``robot`` (Panda model),
``camera`` (intrinsics, exact ellipsoid projection), ``depth`` (D415-like noise), ``render`` (headless
MuJoCo rendering), ``occlusion`` (leaf placement to a requested occlusion ratio), ``scene`` (the harvest
scene with physics), ``dataset`` (the generator). ``service`` wires the scene to Zenoh; ``cli`` adds the
``harvest dataset`` command. MuJoCo is imported lazily inside the modules that need it.

MuJoCo picks its OpenGL platform when it is first imported, so the package sets the headless default here,
before any of its modules can import it: every entry point (``harvest run sim``, ``harvest dataset``,
``python -m harvest_sim.cli``, a test) renders without ``MUJOCO_GL`` in the environment; an explicit choice
(e.g. ``MUJOCO_GL=osmesa``) is kept.
"""

import os as _os


def _default_gl_platform() -> None:
    _os.environ.setdefault("MUJOCO_GL", "egl")
    if _os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
        _os.environ.setdefault("PYOPENGL_PLATFORM", _os.environ["MUJOCO_GL"])


_default_gl_platform()

__version__ = "0.1.0"
