"""The franka backend's start with the real pinned pylibfranka: no robot at the address, a robot that speaks
another libfranka version, or no real-time kernel: each fails at connect with libfranka's own reason and the fix.
The wrong version comes from a Control unit stand-in that answers libfranka's connect with the status
``kIncompatibleLibraryVersion`` and server version 5 (a FER Panda's, libfranka 0.9), in its own process
(pylibfranka's connect holds the GIL)."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

from harvest_arm.errors import BackendError
from tests.helpers import wait_until

from .conftest import FrankySim, _free_loopback, _requirements, stop_pid

pytestmark = pytest.mark.integration

# libfranka's connect: header (command uint32, id uint32, size uint32) + version uint16 + UDP port uint16; the
# reply: the same header, status uint8, version uint16 (packed), padding.
OLD_ROBOT = textwrap.dedent(
    """
    import socket, struct, sys
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind((sys.argv[1], 1337))
    srv.listen(1)
    print("listening", flush=True)
    c, _ = srv.accept()
    cmd, cid, size = struct.unpack("<III", c.recv(16)[:12])
    c.sendall(struct.pack("<III", 0, cid, 20) + struct.pack("<BH5x", 1, 5))
    c.recv(1)
    """
)


@pytest.fixture
def old_robot(tmp_path):
    _requirements()
    host = _free_loopback()
    log = tmp_path / "old-robot.log"
    with open(log, "w") as out:
        proc = subprocess.Popen([sys.executable, "-c", OLD_ROBOT, host], stdout=out, stderr=subprocess.STDOUT)
    try:
        wait_until(lambda: "listening" in log.read_text(), 30.0, "the old robot listening", proc=proc)
        yield host
    finally:
        stop_pid(proc)


def test_no_robot_at_the_address_names_fci_and_the_fix() -> None:
    _requirements()
    from harvest_arm.backends.franka import FrankaBackend

    host = _free_loopback()
    with pytest.raises(BackendError) as exc:
        FrankaBackend(host, realtime=False).connect()
    text = str(exc.value)
    assert host in text and "libfranka: Connection to FCI refused" in text, text  # libfranka's reason
    assert "fix: activate FCI in Desk" in text, text


def test_a_robot_of_another_libfranka_version_names_the_version_table(old_robot) -> None:
    from harvest_arm.backends.franka import FrankaBackend

    with pytest.raises(BackendError) as exc:
        FrankaBackend(old_robot, realtime=False).connect()
    text = str(exc.value)
    assert "Incompatible library version (server version: 5, library version: 10)" in text, text
    assert "compatibility_with_images" in text and "FER Panda" in text, text


@pytest.mark.slow
def test_no_realtime_kernel_names_the_realtime_setup(franky: FrankySim) -> None:
    """kEnforce (the default, as a robot PC runs) on this machine without PREEMPT_RT: libfranka refuses."""
    import os

    from harvest_arm.backends.franka import FrankaBackend

    if "PREEMPT_RT" in os.uname().version:
        pytest.skip("this machine runs a real-time kernel")
    backend = FrankaBackend(franky.host, use_hand=False)
    try:
        with pytest.raises(BackendError) as exc:
            backend.connect()
    finally:
        backend.disconnect()
    text = str(exc.value)
    assert "Realtime" in text or "realtime" in text, text  # libfranka's reason
    assert "PREEMPT_RT" in text, text
