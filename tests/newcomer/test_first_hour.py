"""A newcomer's first hour: the README's documented commands, run as written on a fresh clone of HEAD.

The clone gets this venv (`harvest` on the PATH, the clone's own code first on PYTHONPATH; the commands are this
venv's entry points), and the stack commands run in a private network namespace, so the README's default endpoint
(tcp/127.0.0.1:7447) is free whatever else runs on the machine. A documented command that fails, fails here.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from tests.conftest import REPO
from tests.helpers import wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

VENV_BIN = Path(sys.executable).parent
README = (REPO / "README.md").read_text()


def section(title: str) -> str:
    text = README.split(f"\n## {title}", 1)[1]
    return text.split("\n## ", 1)[0]


def first_hour(prefix: str) -> str:
    """The first-hour line starting with ``prefix``, without its comment and its trailing `&`."""
    [block] = re.findall(r"```bash\n(.*?)```", section("The first hour"), re.S)
    for line in block.splitlines():
        words = shlex.split(line, comments=True)
        if words and shlex.join(words).startswith(prefix):
            return shlex.join(w for w in words if w != "&")
    pytest.fail(f"README.md's first hour has no `{prefix} ...` line")


def real_photos() -> Path | None:
    """The real-photo folder beside the clone (`../shared/real-citrus`): CI clones main beside `shared/`."""
    for parent in REPO.parents:
        if (parent / "shared/real-citrus").is_dir():
            return parent / "shared"
    return None


class Newcomer:
    """A fresh clone and a private network namespace to run its commands in."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.clone = root / "amodal-harvest"
        subprocess.run(["git", "clone", "-q", str(REPO), str(self.clone)], check=True, timeout=120)
        if shared := real_photos():
            (root / "shared").symlink_to(shared)
        services = sorted(str(p) for p in (self.clone / "services").iterdir() if (p / "pyproject.toml").is_file())
        self.env = {
            **os.environ,
            "PATH": f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}",
            "VIRTUAL_ENV": str(VENV_BIN.parent),
            "PYTHONPATH": os.pathsep.join([str(self.clone), *services]),
            "PYTHONUNBUFFERED": "1",
        }
        self.netns = subprocess.Popen(["unshare", "--net", "sleep", "3600"])
        wait_until(lambda: self._ns() != os.readlink("/proc/self/ns/net"), 10, "the network namespace")
        subprocess.run(self.wrap("ip link set lo up"), check=True, timeout=10)
        self.background: list[subprocess.Popen] = []

    def _ns(self) -> str:
        try:
            return os.readlink(f"/proc/{self.netns.pid}/ns/net")
        except OSError:
            return ""

    def wrap(self, command: str) -> list[str]:
        return ["nsenter", f"--target={self.netns.pid}", "--net", "--", "bash", "-c", command]

    def run(self, command: str, timeout: float = 300, cwd: Path | None = None) -> subprocess.CompletedProcess:
        return subprocess.run(
            self.wrap(command),
            cwd=cwd or self.clone,
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    def start(self, command: str, log: str) -> subprocess.Popen:
        out = open(self.root / log, "w")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            self.wrap(f"exec {command}"), cwd=self.clone, env=self.env, stdout=out, stderr=subprocess.STDOUT
        )
        self.background.append(proc)
        return proc

    def log(self, name: str) -> str:
        return (self.root / name).read_text(errors="replace")

    def stop(self, proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 30) -> int:
        if proc.poll() is None:
            proc.send_signal(sig)
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        return proc.returncode

    def close(self) -> None:
        for proc in reversed(self.background):
            self.stop(proc, signal.SIGTERM, 20)
        self.netns.kill()
        self.netns.wait(10)


def _failed(cp: subprocess.CompletedProcess) -> str:
    return f"exit {cp.returncode}\n--- stdout\n{cp.stdout[-3000:]}\n--- stderr\n{cp.stderr[-3000:]}"


@pytest.fixture(scope="module")
def newcomer(tmp_path_factory):
    for tool in ("git", "unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} is not installed")
    probe = subprocess.run(["unshare", "--net", "true"], capture_output=True, timeout=10)
    if probe.returncode != 0:
        pytest.skip(f"no private network namespace here (unshare --net: {probe.stderr.decode().strip()})")
    n = Newcomer(tmp_path_factory.mktemp("newcomer"))
    yield n
    n.close()


@pytest.fixture(scope="module")
def stack(newcomer):
    """`harvest launch deploy/launch/sim-stack.toml &`, until `harvest status` lists its four services."""
    proc = newcomer.start(first_hour("harvest launch"), "launch.log")

    def all_up():
        cp = newcomer.run("harvest status", timeout=30)
        return cp.returncode == 0 and all(s in cp.stdout for s in ("sim", "perception", "localiser", "arm"))

    wait_until(all_up, 180, "the sim stack's four services in `harvest status`", poll=1.0, proc=proc)
    yield proc
    newcomer.stop(proc, signal.SIGTERM)


def test_demo_one_trial(newcomer):
    cp = newcomer.run(first_hour("harvest demo"), timeout=600)
    assert cp.returncode == 0, _failed(cp)
    results = list((newcomer.clone / "runs/demo").glob("*/results.json"))
    assert results, "the demo wrote no runs/demo/<time>/results.json"


def test_status_lists_the_stack(newcomer, stack):
    cp = newcomer.run(first_hour("harvest status"), timeout=60)
    assert cp.returncode == 0, _failed(cp)


def test_the_python_subscriber_snippet(newcomer, stack):
    [snippet] = re.findall(r"```python\n(.*?)```", section("Subscribing to the mask stream"), re.S)
    script = newcomer.root / "subscriber.py"
    script.write_text(snippet.replace("<robot-host>", "127.0.0.1"))  # the README's placeholder for the robot's host
    cp = newcomer.run(f"python {script}", timeout=120)
    assert cp.returncode == 0, _failed(cp)
    assert cp.stdout.strip(), "the snippet printed nothing"


def test_echo_masks(newcomer, stack):
    proc = newcomer.start(first_hour("harvest echo masks"), "echo.log")
    wait_until(lambda: "instances" in newcomer.log("echo.log"), 120, "a decoded mask message", poll=0.5, proc=proc)
    assert newcomer.stop(proc) in (0, -signal.SIGINT, 130), newcomer.log("echo.log")[-3000:]


def test_record_then_reinfer(newcomer, stack):
    mcap = newcomer.clone / "demo.mcap"
    proc = newcomer.start(first_hour("harvest record"), "record.log")
    # a few frames and their masks recorded (the file grows as chunks are flushed)
    wait_until(lambda: "recorder ready" in newcomer.log("record.log"), 60, "the recorder", poll=0.5, proc=proc)
    wait_until(lambda: mcap.is_file() and mcap.stat().st_size > 1_000_000, 120, "1 MB recorded", poll=0.5, proc=proc)
    assert newcomer.stop(proc) == 0, newcomer.log("record.log")[-3000:]
    assert "written" in newcomer.log("record.log")


def test_reinfer_with_the_packaged_model(newcomer):
    if not (newcomer.clone / "demo.mcap").is_file():
        pytest.skip("no recording (test_record_then_reinfer failed)")
    cp = newcomer.run(first_hour("harvest reinfer"), timeout=300)
    assert cp.returncode == 0, _failed(cp)
    assert (newcomer.clone / "reinfer.mcap").stat().st_size > 0


def test_status_shows_an_estopped_arm(newcomer, stack):
    cp = newcomer.run(first_hour("harvest estop"), timeout=60)
    assert cp.returncode == 0, _failed(cp)
    status = newcomer.run("harvest status", timeout=60)
    assert status.returncode == 0, _failed(status)
    [arm] = [ln for ln in status.stdout.splitlines() if re.search(r"\barm\b", ln)][:1]
    assert re.search(r"E-?STOP", arm.upper()) and not re.search(r"\bOK\b", arm), status.stdout


def test_replay_the_recording(newcomer, stack):
    if not (newcomer.clone / "demo.mcap").is_file():
        pytest.skip("no recording (test_record_then_reinfer failed)")
    newcomer.stop(stack, signal.SIGTERM)  # README: `kill %1`
    router = newcomer.start(first_hour("harvest router"), "router.log")
    wait_until(lambda: newcomer.run("harvest status", timeout=30).returncode == 0, 60, "the router", poll=0.5,
               proc=router)  # fmt: skip
    t0 = time.monotonic()
    cp = newcomer.run(first_hour("harvest replay"), timeout=300)
    assert cp.returncode == 0, _failed(cp)
    assert time.monotonic() - t0 < 300
    newcomer.stop(router)


def test_photo_check_on_the_real_photos(newcomer):
    if not (newcomer.root / "shared/real-citrus").is_dir():
        pytest.skip("no real-photo folder beside the clone (../shared/real-citrus)")
    cp = newcomer.run(first_hour("harvest photo-check"), timeout=600)
    assert cp.returncode == 0, _failed(cp)
    assert "best recall at P >= 0.5" in cp.stdout


def test_edge_install_into_a_fresh_venv(newcomer):
    """The README's edge install: only core and perception, then the commands it documents (their --help)."""
    blocks = re.findall(r"```bash\n(.*?)```", section("Install one service on an edge device"), re.S)
    [pip] = [ln.split("#")[0].strip() for b in blocks for ln in b.splitlines() if ln.startswith("pip install")]
    venv = newcomer.root / "edge"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True, timeout=120)
    env = {k: v for k, v in newcomer.env.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env["PATH"] = f"{venv / 'bin'}{os.pathsep}{os.environ['PATH']}"
    cp = subprocess.run(pip, shell=True, cwd=newcomer.clone, env=env, capture_output=True, text=True, timeout=600)
    assert cp.returncode == 0, _failed(cp)
    for command in ("harvest --help", "harvest run perception --help", "harvest photo-check --help"):
        cp = subprocess.run(command, shell=True, cwd=newcomer.root, env=env, capture_output=True, text=True,
                            timeout=120)  # fmt: skip
        assert cp.returncode == 0, f"{command}: {_failed(cp)}"
    # photo-check runs whole in the edge install (no matplotlib there: the PR plot is skipped, with a message)
    photos = newcomer.root / "edge-photos"
    photos.mkdir()
    img = np.full((480, 640, 3), (40, 90, 40), np.uint8)
    cv2.circle(img, (200, 200), 32, (20, 130, 245), -1)
    cv2.imwrite(str(photos / "p.png"), img)
    (photos / "p.json").write_text(json.dumps({"boxes": [[168, 168, 232, 232]]}))
    cp = subprocess.run(["harvest", "photo-check", str(photos), "--fruit-px", "64", "--no-progress", "-o",
                         str(newcomer.root / "edge-pc")], cwd=newcomer.root, env=env, capture_output=True, text=True,
                        timeout=300)  # fmt: skip
    assert cp.returncode == 0 and "matplotlib is not installed" in cp.stderr, _failed(cp)
    heavy = subprocess.run(
        [str(venv / "bin/python"), "-c", "import importlib.util as u; print([m for m in ('torch', 'mujoco') if u.find_spec(m)])"],
        capture_output=True, text=True, timeout=60, env=env,
    )  # fmt: skip
    assert heavy.stdout.strip() == "[]", heavy.stdout + heavy.stderr
