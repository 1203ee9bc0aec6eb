"""Driver of a serial (UART/USB-CDC) parallel gripper with an e-stop input, over pyserial.

Line protocol (ASCII, one message per line, ``\\n`` terminated, fields separated by single spaces, SI units):

host -> device
    ``W <width_m> <speed_m_s> <force_n>``   move the fingers to width_m; stop on contact pushing with force_n
    ``S``                                    report status
    ``H``                                    halt the fingers where they are
device -> host (replies, in order, one per request)
    ``OK <width_m> <grasped 0|1>``           the move/halt finished (``W``, ``H``) or the status (``S``)
    ``ERR <reason text>``                    the request was refused or failed
device -> host (unsolicited, any time)
    ``ESTOP [reason text]``                  the e-stop button was pressed: the host halts the arm at once

A move is asynchronous: :meth:`SerialGripper.start_move` writes ``W`` and returns; :meth:`SerialGripper.poll`
returns the reply once it has arrived, so the arm's control loop keeps checking the e-stop meanwhile.
Unparseable lines are counted and logged, never raised into the reader thread.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from harvest_arm.errors import GripperError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GripperReply:
    width_m: float
    grasped: bool


def format_move(width_m: float, speed_m_s: float, force_n: float) -> bytes:
    for name, v in (("width_m", width_m), ("speed_m_s", speed_m_s), ("force_n", force_n)):
        if not math.isfinite(v) or v < 0:
            raise GripperError(f"gripper {name} {v} must be finite and >= 0")
    return f"W {width_m:.5f} {speed_m_s:.4f} {force_n:.2f}\n".encode("ascii")


def parse_reply(line: str) -> GripperReply:
    """``OK <width> <0|1>`` -> reply; ``ERR ...`` -> GripperError; anything else -> ValueError."""
    parts = line.split()
    if parts and parts[0] == "ERR":
        raise GripperError(f"gripper error: {' '.join(parts[1:]) or 'unspecified'}")
    if len(parts) != 3 or parts[0] != "OK" or parts[2] not in ("0", "1"):
        raise ValueError(f"not a reply: {line!r}")
    width = float(parts[1])
    if not math.isfinite(width) or width < 0:
        raise ValueError(f"bad width in {line!r}")
    return GripperReply(width, parts[2] == "1")


class SerialGripper:
    """Talks the line protocol above on a serial port (``serial_for_url`` form: a device path or URL)."""

    def __init__(
        self, port: str, baud: int = 115200, on_estop: Callable[[str], None] | None = None, reply_timeout_s: float = 3.0
    ) -> None:
        self.port_name = port
        self.baud = baud
        self.on_estop = on_estop
        self.reply_timeout_s = reply_timeout_s
        self.malformed = 0
        self._replies: queue.Queue[str] = queue.Queue()
        self._pending: float | None = None
        self._serial: Any = None  # a pyserial port once opened
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self._write_lock = threading.Lock()

    # --- lifecycle ----------------------------------------------------------------------------------------
    def open(self) -> None:
        import serial  # pyserial

        try:
            self._serial = serial.serial_for_url(self.port_name, baudrate=self.baud, timeout=0.05)
        except (serial.SerialException, ValueError) as exc:
            raise GripperError(f"cannot open gripper port {self.port_name}: {exc}") from exc
        self._stop.clear()
        self._reader = threading.Thread(target=self._read_loop, name="gripper-serial", daemon=True)
        self._reader.start()

    def close(self) -> None:
        self._stop.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
            self._reader = None
        if self._serial is not None:
            self._serial.close()
            self._serial = None

    def __enter__(self) -> SerialGripper:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- reader -------------------------------------------------------------------------------------------
    def _read_loop(self) -> None:
        buf = b""
        while not self._stop.is_set():
            try:
                chunk = self._serial.read(256)
            except Exception as exc:  # port gone: treat as an e-stop condition, the arm must not run blind
                log.error("gripper port %s failed: %s", self.port_name, exc)
                if self.on_estop:
                    self.on_estop(f"gripper serial port failed: {exc}")
                return
            if not chunk:
                continue
            buf += chunk
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                self._handle(raw.decode("ascii", errors="replace").strip())

    def _handle(self, line: str) -> None:
        if not line:
            return
        if line == "ESTOP" or line.startswith("ESTOP "):
            reason = line[5:].strip() or "serial e-stop input"
            if self.on_estop:
                self.on_estop(f"serial: {reason}")
            return
        if line.startswith(("OK", "ERR")):
            self._replies.put(line)
            return
        self.malformed += 1
        log.warning("gripper: ignored unparseable line %r (%d so far)", line, self.malformed)

    # --- requests -----------------------------------------------------------------------------------------
    def _write(self, data: bytes) -> None:
        if self._serial is None:
            raise GripperError("gripper port is not open")
        with self._write_lock:
            self._serial.write(data)
            self._serial.flush()

    def start_move(self, width_m: float, speed_m_s: float, force_n: float, now_s: float | None = None) -> None:
        """Send ``W``; the reply is collected by :meth:`poll`."""
        import time

        if self._pending is not None:
            raise GripperError("a gripper move is already in progress")
        while not self._replies.empty():  # late replies of an abandoned request
            self._replies.get_nowait()
        self._write(format_move(width_m, speed_m_s, force_n))
        self._pending = time.monotonic() if now_s is None else now_s

    def poll(self) -> GripperReply | None:
        """The reply of the move in progress if it has arrived (raises GripperError on ``ERR``/timeout)."""
        import time

        if self._pending is None:
            raise GripperError("no gripper move in progress")
        try:
            line = self._replies.get_nowait()
        except queue.Empty:
            if time.monotonic() - self._pending > self.reply_timeout_s:
                self._pending = None
                raise GripperError(f"no reply from the gripper within {self.reply_timeout_s:.1f} s") from None
            return None
        self._pending = None
        try:
            return parse_reply(line)
        except ValueError as exc:
            raise GripperError(f"gripper sent a bad reply: {exc}") from exc

    def request(self, line: str, timeout_s: float | None = None) -> GripperReply:
        """Blocking request (``S`` or ``H``), for status and halting."""
        if self._pending is not None and line != "H":
            raise GripperError("a gripper move is in progress")
        self._write(line.encode("ascii") + b"\n")
        try:
            reply = self._replies.get(timeout=timeout_s or self.reply_timeout_s)
        except queue.Empty:
            raise GripperError(f"no reply to {line!r} within {timeout_s or self.reply_timeout_s:.1f} s") from None
        self._pending = None
        try:
            return parse_reply(reply)
        except ValueError as exc:
            raise GripperError(f"gripper sent a bad reply: {exc}") from exc

    def status(self) -> GripperReply:
        return self.request("S")

    def halt(self) -> GripperReply:
        return self.request("H")
