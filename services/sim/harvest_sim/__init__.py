"""MuJoCo simulator of the Amodal Harvest cell and the synthetic amodal citrus dataset.

Pure modules (no Zenoh): ``tree`` (procedural tree layout), ``mjcf`` (scene XML), ``robot`` (Panda model),
``camera`` (intrinsics, exact ellipsoid projection), ``depth`` (D415-like noise), ``render`` (headless
MuJoCo rendering), ``occlusion`` (leaf placement to a requested occlusion ratio), ``scene`` (the harvest
scene with physics), ``dataset`` (the generator). ``service`` wires the scene to Zenoh; ``cli`` adds the
``harvest dataset`` command. MuJoCo is imported lazily inside the modules that need it.
"""

__version__ = "0.1.0"
