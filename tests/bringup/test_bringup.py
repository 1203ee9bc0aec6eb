from __future__ import annotations

from importlib.resources import files

from harvest_core.cli import discover_services
from harvest_core.launch import load_manifest
from tests.conftest import REPO


def test_launch_manifests_name_installed_services():
    services = set(discover_services())
    for path in [files("harvest_bringup") / "manifests/demo.toml", *sorted((REPO / "deploy/launch").glob("*.toml"))]:
        manifest = load_manifest(path)
        for proc in manifest.processes:
            if proc.cmd[:2] == ["harvest", "run"]:
                assert proc.cmd[2] in services, f"{path}: {proc.cmd[2]} is not an installed service"
                assert proc.service == proc.cmd[2]


def test_manifests_keep_the_real_hardware_deadman_and_sim_ground_truth():
    for path in [files("harvest_bringup") / "manifests/demo.toml", REPO / "deploy/launch/sim-stack.toml"]:
        manifest = load_manifest(path)
        for proc in manifest.processes:
            assert not any("deadman" in a for a in proc.cmd), f"{path}: {proc.name} loosens the deadman"
        [sim] = [p for p in manifest.processes if p.service == "sim"]
        assert "--gt-masks" in sim.cmd and "n_fruits=1" in sim.cmd
