"""Loopback fixtures for the recorder tests: a Zenoh router on a free port, recorder/replay subprocesses."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.session import ZenohSettings, open_session
from harvest_record.constants import READY_LINE

HARVEST = str(Path(sys.executable).with_name("harvest"))
WAIT_S = 30.0  # generous: the CI machine is shared with a training job


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Router:
    endpoint: str
    session: zenoh.Session


@pytest.fixture
def router() -> Iterator[Router]:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    session = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
    try:
        yield Router(endpoint, session)
    finally:
        session.close()


def wait_for(predicate, timeout: float = WAIT_S, what: str = "condition", poll: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


@dataclass
class Proc:
    popen: subprocess.Popen
    stderr_path: Path
    stdout_path: Path

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace")

    def stdout(self) -> str:
        return self.stdout_path.read_text(errors="replace")

    def wait(self, timeout: float = WAIT_S) -> int:
        return self.popen.wait(timeout)

    def terminate(self, timeout: float = WAIT_S) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
        return self.popen.wait(timeout)

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait(WAIT_S)


def spawn(args: list[str], tmp: Path, name: str) -> Proc:
    out, err = tmp / f"{name}.stdout", tmp / f"{name}.stderr"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(out, "wb") as fo, open(err, "wb") as fe:
        p = subprocess.Popen([HARVEST, *args], stdout=fo, stderr=fe, env=env)
    return Proc(p, err, out)


@pytest.fixture
def procs() -> Iterator[list[Proc]]:
    started: list[Proc] = []
    yield started
    for p in started:
        p.kill()


def start_recorder(procs: list[Proc], router: Router, tmp: Path, out: Path, *args: str) -> Proc:
    p = spawn(["record", "-o", str(out), "-e", router.endpoint, *args], tmp, f"record-{len(procs)}")
    procs.append(p)

    def ready() -> bool:
        if p.popen.poll() is not None:
            raise AssertionError(f"recorder exited {p.popen.returncode}:\n{p.stderr()}")
        return READY_LINE in p.stderr()

    wait_for(ready, what="the recorder's ready line")
    return p


def wait_matching(session: zenoh.Session, key: str, timeout: float = WAIT_S) -> None:
    """Until a subscriber for ``key`` is known to ``session`` (no fixed sleeps)."""
    probe = session.declare_publisher(key)
    try:
        wait_for(lambda: probe.matching_status.matching, timeout, f"a subscriber on {key}")
    finally:
        probe.undeclare()


def make_frame(seq: int, stamp_ns: int, w: int = 64, h: int = 48, codec: str = "rgb8", robot: str = "panda0"):
    rng = np.random.default_rng(seq)
    rgb = rng.integers(0, 255, (h, w, 3), dtype=np.uint8)
    depth = rng.integers(300, 1200, (h, w), dtype=np.uint16)
    return encode_rgbd(rgb, depth, intrinsics_msg(w, h, 60.0, 60.0, w / 2, h / 2), stamp_ns, seq, robot, rgb_codec=codec)
