"""`harvest demo --backend franka`: the launch side (the packaged manifest, the arm started once franky-sim
listens, the option's validation). The run itself is lab/experiments/franka-demo/ (docs/hardware.md)."""

from __future__ import annotations

import socket
import subprocess
import sys
from importlib.resources import files

import pytest

from harvest_core.errors import ConfigError


def test_the_franka_manifest_starts_franky_sim_the_mirror_and_the_franka_arm() -> None:
    from harvest_bringup.cli import MANIFESTS
    from harvest_core.launch import load_manifest

    m = load_manifest(str(files("harvest_bringup") / MANIFESTS["franka"]))
    procs = {p.name: p for p in m.processes}
    assert list(procs) == ["franky-sim", "sim", "perception", "localiser", "arm"]  # the robot first
    fs = procs["franky-sim"]
    assert fs.cmd[:3] == ["python", "-m", "franky_sim.run_server"] and fs.service == "-" and not fs.connect
    host = fs.cmd[fs.cmd.index("--hostname") + 1]
    assert "robot=external" in procs["sim"].cmd and "n_fruits=1" in procs["sim"].cmd
    arm = procs["arm"].cmd
    assert arm[:4] == ["python", "-m", "harvest_bringup.wait_listening", f"{host}:1337"]
    assert {"backend=franka", f"franka_ip={host}", "franka_realtime=false"} <= set(arm)


def test_backend_option_is_validated() -> None:
    from harvest_bringup.trial_config import DemoConfig

    assert DemoConfig(backend="franka").backend == "franka"
    with pytest.raises(ConfigError, match="backend"):
        DemoConfig(backend="panda")


def test_wait_listening_runs_the_command_once_a_server_listens(tmp_path) -> None:
    from harvest_bringup.wait_listening import listening

    with socket.socket() as srv:
        srv.bind(("127.0.0.1", 0))
        port = srv.getsockname()[1]
        srv.listen()
        assert listening("127.0.0.1", port)
        out = tmp_path / "ran"
        code = subprocess.call(
            [sys.executable, "-m", "harvest_bringup.wait_listening", f"127.0.0.1:{port}", "5", "--", "touch", str(out)]
        )
        assert code == 0 and out.exists()
    with socket.socket() as s:  # nothing there: gives up after its timeout, saying so
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    r = subprocess.run(
        [sys.executable, "-m", "harvest_bringup.wait_listening", f"127.0.0.1:{free}", "0.5", "--", "true"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 1 and "nothing listens" in r.stderr
