"""sd_notify: a service under systemd (Type=notify) says READY when it is alive, beats the watchdog, says STOPPING."""

from __future__ import annotations

import os
import signal
import socket
import time

import pytest

from harvest_core.sdnotify import SystemdNotifier


@pytest.fixture
def notify_socket(tmp_path):
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(0.2)
    yield path, sock
    sock.close()


def _drain(sock, until: str | None = None, timeout_s: float = 20.0) -> list[str]:
    got: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            got.extend(sock.recv(4096).decode().splitlines())
        except TimeoutError:
            if until is None:
                break
        if until is not None and until in got:
            break
    return got


def test_notifier_speaks_the_protocol(notify_socket):
    path, sock = notify_socket
    n = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "2000000"})
    assert n.enabled and n.watchdog_s == 2.0
    assert n.ready("arm: HEALTH_OK") and n.watchdog() and n.stopping()
    assert _drain(sock) == ["READY=1", "STATUS=arm: HEALTH_OK", "WATCHDOG=1", "STOPPING=1"]
    n.close()


def test_without_systemd_nothing_is_sent_and_a_foreign_watchdog_is_ignored(notify_socket):
    path, sock = notify_socket
    off = SystemdNotifier({})
    assert not off.enabled and not off.ready() and not off.watchdog()
    other = SystemdNotifier({"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000", "WATCHDOG_PID": str(os.getpid() + 1)})
    assert other.watchdog_s is None and not other.watchdog()  # the watchdog is another process's
    assert SystemdNotifier({"NOTIFY_SOCKET": "relative/path"}).enabled is False
    assert _drain(sock) == []


def test_abstract_socket_address():
    from harvest_core.sdnotify import _address

    assert _address("@harvest/notify") == b"\0harvest/notify" and _address("/run/x") == "/run/x"


@pytest.mark.integration
def test_a_service_under_systemd_is_ready_when_alive_beats_and_says_stopping(notify_socket, router_endpoint):
    from tests.conftest import HARVEST, spawn

    path, sock = notify_socket
    proc = spawn(
        HARVEST, "run", "localiser", "--connect", router_endpoint, "--robot", "sdn",
        env={"NOTIFY_SOCKET": path, "WATCHDOG_USEC": "1000000"},
    )  # fmt: skip
    try:
        got = _drain(sock, until="READY=1", timeout_s=60)
        assert "READY=1" in got, (got, proc.poll())
        assert any(line.startswith("STATUS=localiser:") for line in got)
        beats = _drain(sock, until=None, timeout_s=3)
        t0 = time.monotonic()
        while beats.count("WATCHDOG=1") < 3 and time.monotonic() - t0 < 10:
            beats += _drain(sock, timeout_s=1)
        assert beats.count("WATCHDOG=1") >= 3  # every half WatchdogSec
        proc.send_signal(signal.SIGTERM)
        assert "STOPPING=1" in _drain(sock, until="STOPPING=1", timeout_s=20)
        assert proc.wait(20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
