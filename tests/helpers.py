"""Helpers every test shares: a free loopback port, waiting on a condition with a timeout (never a fixed
sleep), liveliness and the health queryable of a service."""

from __future__ import annotations

import importlib.util
import socket
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import TypeVar

from harvest.v1 import health_pb2
from harvest_core.keys import alive_key, health_key

T = TypeVar("T")
WAIT_S = 30.0  # generous: the CI machine is shared with a training job
REPO = Path(__file__).resolve().parents[1]


def load_script(name: str) -> ModuleType:
    """A script of lab/scripts/ (a file with dashes, not a package) as a module, for testing its functions."""
    path = REPO / "lab" / "scripts" / name
    spec = importlib.util.spec_from_file_location(path.stem.replace("-", "_"), path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (the OS picks it)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(
    predicate: Callable[[], T],
    timeout: float = WAIT_S,
    what: str = "condition",
    poll: float = 0.02,
    proc: subprocess.Popen | None = None,
) -> T:
    """The first truthy value of ``predicate()``, polled every ``poll`` s; AssertionError naming ``what`` after
    ``timeout`` s, or at once when ``proc`` (a service under test) has exited."""
    deadline = time.monotonic() + timeout
    tick = threading.Event()
    while True:
        value = predicate()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            err = proc.stderr.read()[-3000:] if proc.stderr else ""
            raise AssertionError(f"process exited ({proc.returncode}) while waiting for {what}: {err}")
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        tick.wait(poll)


def is_alive(session, robot: str, service: str) -> bool:
    return any(r.ok is not None for r in session.liveliness().get(alive_key(robot, service), timeout=0.5))


def wait_alive(session, robot: str, service: str, timeout: float = WAIT_S, proc=None) -> None:
    """Until the service's liveliness token is visible (it declares it once ready)."""
    wait_until(lambda: is_alive(session, robot, service), timeout, f"{service} alive", poll=0.05, proc=proc)


def query_health(session, robot: str, service: str, timeout: float = 2.0) -> health_pb2.Health | None:
    """The service's Health reply, or None when it does not answer within ``timeout``."""
    for reply in session.get(health_key(robot, service), timeout=timeout):
        if reply.ok is not None:
            return health_pb2.Health.FromString(reply.ok.payload.to_bytes())
    return None


def wait_matching(session, key: str, timeout: float = WAIT_S) -> None:
    """Until a subscriber for ``key`` is known to ``session``: what a one-shot publication needs first."""
    probe = session.declare_publisher(key)
    try:
        wait_until(lambda: probe.matching_status.matching, timeout, f"a subscriber on {key}")
    finally:
        probe.undeclare()


def stop_processes(procs, timeout_s: float = 15.0) -> None:
    """SIGTERM every process still running, then wait for each (SIGKILL after ``timeout_s``)."""
    procs = list(procs)
    for p in procs:
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=timeout_s)
        except Exception:
            p.kill()


def robot_stamped(session, robot: str, msg, wait_s: float = 5.0):
    """``msg`` with ``header.robot_id`` and ``header.stamp_ns`` on ``robot``'s clock (from its joint states): the
    arm refuses an unstamped, stale or future command."""
    from harvest_core.robot_clock import RobotClock

    with RobotClock(session, robot) as clock:
        clock.stamp(msg, wait_s)
    msg.header.robot_id = robot
    assert msg.header.stamp_ns > 0, f"no joint state from {robot} within {wait_s:g} s to stamp a command with"
    return msg
