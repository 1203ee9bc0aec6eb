from __future__ import annotations

import sys

import pytest

from harvest_core.errors import ConfigError
from harvest_core.launch import Launcher, LaunchError, manifest_from_dict
from tests.conftest import REPO
from tests.helpers import free_port


def _manifest(extra: dict | None = None, procs: list | None = None):
    tree = {
        "launch": {
            "name": "t",
            "robot_id": "spine",
            "router_listen": [f"tcp/127.0.0.1:{free_port()}"],
            "ready_timeout_s": 20,
            "stop_grace_s": 3,
        },
        "process": procs
        if procs is not None
        else [
            {
                "name": "echo",
                "service": "spine-echo",
                "cmd": ["python", "-m", "tests.integration.spine_echo"],
                "env": {"PYTHONPATH": str(REPO)},
                "connect": False,
            }
        ],
    }
    tree["launch"].update(extra or {})
    return tree


def test_bad_manifest_names_the_field():
    with pytest.raises(ConfigError, match="process.x.restart"):
        manifest_from_dict(_manifest(procs=[{"name": "x", "cmd": ["true"], "restart": "always"}]))
    with pytest.raises(ConfigError, match="process.x.cmd"):
        manifest_from_dict(_manifest(procs=[{"name": "x", "cmd": []}]))
    with pytest.raises(ConfigError, match="launch.colour"):
        manifest_from_dict(_manifest(extra={"colour": "red"}))


def test_launcher_starts_waits_for_liveliness_and_stops(tmp_path):
    tree = _manifest({"log_dir": str(tmp_path)})
    # spine_echo takes its endpoint as argv[1]
    tree["process"][0]["cmd"].append(tree["launch"]["router_listen"][0])
    m = manifest_from_dict(tree)
    with Launcher(m) as launcher:
        assert launcher.is_alive("spine", "spine-echo")
        proc = launcher.procs["echo"]
    assert proc.poll() is not None, "the launcher must stop its processes"
    assert (tmp_path / "echo.log").read_text()


def test_a_process_that_dies_before_ready_fails_the_launch(tmp_path):
    m = manifest_from_dict(
        _manifest(
            {"log_dir": str(tmp_path)},
            procs=[{"name": "bad", "cmd": [sys.executable, "-c", "raise SystemExit(3)"], "connect": False}],
        )
    )
    with pytest.raises(LaunchError, match="status 3"):
        Launcher(m).__enter__()
