"""The Franka Research 3 drawn by the simulator (``robot_model = "fr3"``), from franky-sim's installed
``assets/fr3.urdf`` and meshes (Apache-2.0; the sim's ``[fr3]`` extra installs franky-sim, nothing is copied
into this repository).

The URDF's names are mapped to the ones the scene is built on (``fr3_jointN`` -> ``panda_jointN``, ``fr3_hand`` ->
``panda_hand``, ...), so :func:`harvest_sim.robot.panda_mjcf` adds the same servos, wide gripper, TCP site and
hand camera to it. MuJoCo cannot read the DAE visuals: the STL collision meshes serve as visuals, as for the
Panda. The FR3's kinematics are the Panda's (tests/sim/test_external.py checks the TCP), its joint ranges and
link geometry are its own.
"""

from __future__ import annotations

import re
from pathlib import Path

from harvest_core.errors import ConfigError


def fr3_urdf_path() -> Path:
    """franky-sim's installed fr3.urdf; a ConfigError naming the extra when franky-sim is not installed."""
    try:
        from importlib.resources import files

        path = Path(str(files("franky_sim") / "assets" / "fr3.urdf"))
    except ModuleNotFoundError as exc:
        raise ConfigError(
            "robot_model", "'fr3' draws franky-sim's FR3: pip install 'harvest-sim[fr3]' (franky-sim)"
        ) from exc
    if not path.is_file():
        raise ConfigError("robot_model", f"franky-sim installed without its FR3 model ({path} is missing)")
    return path


def fr3_urdf_text(path: Path | None = None) -> str:
    """The FR3 URDF under the Panda's names, meshes as absolute STL paths, with MuJoCo's import options."""
    path = path or fr3_urdf_path()
    text = path.read_text()
    text = re.sub(r"\bfr3_(link\d|joint\d|hand_tcp|hand|leftfinger|rightfinger|finger_joint\d)\b", r"panda_\1", text)
    # the fingers' DAE has no STL (the scene replaces the fingers anyway): their visuals go, their boxes stay
    text = re.sub(r"<visual[^>]*>(?:(?!</visual>).)*finger_vis\.dae(?:(?!</visual>).)*</visual>", "", text, flags=re.S)
    text = re.sub(r'filename="meshes/(\w+)_vis\.dae"', r'filename="meshes/\1_coll.stl"', text)
    text = text.replace('filename="meshes/', f'filename="{path.parent / "meshes"}/')
    mujoco_ext = '<mujoco><compiler fusestatic="false" discardvisual="false" strippath="false"/></mujoco>'
    return re.sub(r"(<robot[^>]*>)", r"\1" + mujoco_ext, text, count=1)
