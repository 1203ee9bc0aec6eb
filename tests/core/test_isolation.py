"""Each service imports with the other services' heavy packages blocked, and declares only its own deps."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tomllib

import pytest

from tests.conftest import REPO, subprocess_env

HEAVY = {"torch", "ultralytics", "mujoco", "pinocchio", "onnxruntime", "cv2", "ruckig", "serial", "mcap"}
HEAVY |= {"pyrealsense2"}  # harvest_camera's realsense backend
# package -> (its modules to import, heavy modules it may use at run time)
SERVICES = {
    "harvest_core": (["harvest_core.cli", "harvest_core.service", "harvest_core.commands"], set()),
    "harvest_perception": (["harvest_perception.service", "harvest_perception.cli"], {"onnxruntime", "cv2"}),
    "harvest_localiser": (["harvest_localiser.service"], {"pinocchio", "cv2"}),
    "harvest_arm": (["harvest_arm.service"], {"pinocchio", "ruckig", "serial"}),
    "harvest_sim": (["harvest_sim.service", "harvest_sim.cli"], {"mujoco", "cv2", "pinocchio"}),
    "harvest_record": (["harvest_record.cli", "harvest_record.bridge"], {"mcap", "cv2", "pinocchio"}),
    # pyrealsense2 is imported only when the realsense backend opens, so even the service imports without it
    "harvest_camera": (["harvest_camera.service"], {"cv2"}),
}
DIST_DIRS = {
    "harvest_core": "core",
    "harvest_perception": "perception",
    "harvest_localiser": "localiser",
    "harvest_arm": "arm",
    "harvest_sim": "sim",
    "harvest_record": "record",
    "harvest_camera": "camera",
}
# What each distribution may not depend on at run time (extras are allowed to).
FORBIDDEN_DEPS = {"torch", "torchvision", "ultralytics", "ultralytics-opencv-headless", "mujoco"}

BLOCKER = """
import sys, importlib.abc
class Block(importlib.abc.MetaPathFinder):
    def __init__(self, names): self.names = names
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in self.names:
            raise ImportError(f'blocked heavy module {name}')
sys.meta_path.insert(0, Block(set(sys.argv[1].split(','))))
import importlib
for mod in sys.argv[2].split(','):
    importlib.import_module(mod)
"""


def _present(pkg: str) -> bool:
    return importlib.util.find_spec(pkg) is not None


@pytest.mark.parametrize("pkg", sorted(SERVICES))
def test_service_imports_without_others_heavy_packages(pkg):
    if not _present(pkg):
        pytest.skip(f"{pkg} not installed in this environment")
    modules, allowed = SERVICES[pkg]
    modules = [pkg] + [m for m in modules if importlib.util.find_spec(m) is not None]
    blocked = sorted(HEAVY - allowed)
    out = subprocess.run(
        [sys.executable, "-c", BLOCKER, ",".join(blocked), ",".join(modules)],
        capture_output=True,
        text=True,
        env=subprocess_env(),
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]


def test_cli_help_needs_no_heavy_package():
    code = BLOCKER + "\nfrom harvest_core.cli import build_parser\nbuild_parser().format_help()\n"
    out = subprocess.run(
        [sys.executable, "-c", code, ",".join(sorted(HEAVY)), "harvest_core"],
        capture_output=True,
        text=True,
        env=subprocess_env(),
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]


@pytest.mark.parametrize("pkg", sorted(DIST_DIRS))
def test_runtime_dependencies_exclude_training_and_simulator(pkg):
    pyproject = REPO / "services" / DIST_DIRS[pkg] / "pyproject.toml"
    if not pyproject.exists():
        pytest.skip(f"{pyproject} not present")
    project = tomllib.loads(pyproject.read_text())["project"]
    names = {
        d.split(";")[0].split("[")[0].split("=")[0].split(">")[0].split("<")[0].strip().lower()
        for d in project.get("dependencies", [])
    }
    forbidden = FORBIDDEN_DEPS - ({"mujoco"} if pkg == "harvest_sim" else set())
    assert not names & forbidden, f"{pkg} depends on {names & forbidden} at run time"
