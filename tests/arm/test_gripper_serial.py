"""The serial gripper driver against a device peer on a pseudo-terminal (os.openpty): the test plays the
firmware side of the line protocol documented in harvest_arm.gripper_serial."""

import os
import threading

import pytest

from harvest_arm.errors import GripperError
from harvest_arm.gripper_serial import SerialGripper, format_move, parse_reply
from tests.helpers import wait_until


class DevicePeer:
    """Firmware side: answers W/S/H; ``object_width_m`` is where the fingers stop on an object."""

    def __init__(self, fd: int, object_width_m: float | None = 0.07) -> None:
        self.fd = fd
        self.object_width_m = object_width_m
        self.width = 0.08
        self.lines: list[str] = []
        self.reply_enabled = True
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def send(self, text: str) -> None:
        os.write(self.fd, text.encode())

    def _run(self) -> None:
        import select

        buf = b""
        while not self._stop.is_set():
            r, _, _ = select.select([self.fd], [], [], 0.02)
            if not r:
                continue
            try:
                buf += os.read(self.fd, 256)
            except OSError:
                return
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                line = raw.decode()
                self.lines.append(line)
                if not self.reply_enabled:
                    continue
                parts = line.split()
                if parts[0] == "W":
                    target = float(parts[1])
                    if float(parts[3]) > 100:
                        self.send("ERR force above 100 N\n")
                        continue
                    grasped = self.object_width_m is not None and target < self.object_width_m
                    self.width = self.object_width_m if grasped else target
                    self.send(f"OK {self.width:.4f} {int(grasped)}\n")
                elif parts[0] in ("S", "H"):
                    self.send(f"OK {self.width:.4f} 0\n")

    def close(self) -> None:
        self._stop.set()
        self._t.join(1.0)


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    path = os.ttyname(slave)
    yield master, path
    os.close(master)
    os.close(slave)


def _wait_reply(g: SerialGripper, timeout_s: float = 2.0):
    return wait_until(g.poll, timeout_s, "a gripper reply", poll=0.005)


def test_grasp_on_an_object_reports_its_width(pty_pair):
    master, path = pty_pair
    peer = DevicePeer(master, object_width_m=0.072)
    try:
        with SerialGripper(path) as g:
            g.start_move(0.0, 0.1, 40.0)
            r = _wait_reply(g)
            assert r.grasped and r.width_m == pytest.approx(0.072)
            assert peer.lines[0] == "W 0.00000 0.1000 40.00"
            g.start_move(0.1, 0.1, 40.0)
            r = _wait_reply(g)
            assert not r.grasped and r.width_m == pytest.approx(0.1)
            assert g.status().width_m == pytest.approx(0.1)
    finally:
        peer.close()


def test_device_error_becomes_a_gripper_error(pty_pair):
    master, path = pty_pair
    peer = DevicePeer(master)
    try:
        with SerialGripper(path) as g:
            g.start_move(0.0, 0.1, 150.0)
            with pytest.raises(GripperError, match="force above 100 N"):
                _wait_reply(g)
    finally:
        peer.close()


def test_silent_device_times_out(pty_pair):
    master, path = pty_pair
    peer = DevicePeer(master)
    peer.reply_enabled = False
    try:
        with SerialGripper(path, reply_timeout_s=0.2) as g:
            g.start_move(0.0, 0.1, 40.0)
            with pytest.raises(GripperError, match="no reply"):
                _wait_reply(g, timeout_s=2.0)
    finally:
        peer.close()


def test_estop_line_fires_the_callback_and_garbage_is_counted(pty_pair):
    master, path = pty_pair
    peer = DevicePeer(master)
    fired = threading.Event()
    reasons = []

    def on_estop(reason):
        reasons.append(reason)
        fired.set()

    try:
        with SerialGripper(path, on_estop=on_estop) as g:
            peer.send("hello?\n")
            peer.send("ESTOP button 2\n")
            assert fired.wait(2.0)
            assert reasons == ["serial: button 2"]
            assert g.malformed == 1
    finally:
        peer.close()


def test_protocol_codec():
    assert format_move(0.05, 0.1, 20) == b"W 0.05000 0.1000 20.00\n"
    with pytest.raises(GripperError):
        format_move(float("nan"), 0.1, 20)
    assert parse_reply("OK 0.0312 1").grasped
    with pytest.raises(GripperError, match="jammed"):
        parse_reply("ERR jammed")
    with pytest.raises(ValueError):
        parse_reply("OK abc")
