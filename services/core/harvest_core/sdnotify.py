"""systemd's readiness protocol (sd_notify), without libsystemd: one datagram per state to ``$NOTIFY_SOCKET``.

A service started by a unit with ``Type=notify`` says ``READY=1`` when it declares its liveliness token (its
subscriptions and queryables exist: the same moment ``harvest status`` and ``harvest launch`` count it as up),
``STATUS=...`` with its health, ``WATCHDOG=1`` from its health loop when the unit sets ``WatchdogSec`` (systemd
then restarts a service whose health loop stopped), and ``STOPPING=1`` when it stops. Without ``NOTIFY_SOCKET``
(not under systemd) every call is a no-op.
"""

from __future__ import annotations

import logging
import os
import socket

log = logging.getLogger(__name__)


class SystemdNotifier:
    def __init__(self, environ: dict[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        self._address = _address(env.get("NOTIFY_SOCKET", ""))
        self._sock: socket.socket | None = None
        usec = env.get("WATCHDOG_USEC", "")
        pid = env.get("WATCHDOG_PID", "")
        # the watchdog is meant for this process only when WATCHDOG_PID is unset or names it
        mine = not pid or (pid.isdigit() and int(pid) == os.getpid())
        self.watchdog_s = int(usec) / 1e6 if usec.isdigit() and int(usec) > 0 and mine else None
        self.sent = 0

    @property
    def enabled(self) -> bool:
        return self._address is not None

    def notify(self, *fields: str) -> bool:
        """Send ``KEY=VALUE`` lines as one datagram; False (logged once at debug) when it cannot be sent."""
        if self._address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
            self._sock.sendto("\n".join(fields).encode(), self._address)
            self.sent += 1
            return True
        except OSError:
            log.debug("sd_notify to %r failed", self._address, exc_info=True)
            return False

    def ready(self, status: str = "") -> bool:
        return self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def status(self, status: str) -> bool:
        return self.notify(f"STATUS={status}")

    def watchdog(self) -> bool:
        return self.watchdog_s is not None and self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _address(value: str) -> str | bytes | None:
    if not value:
        return None
    if value.startswith("@"):  # abstract namespace socket
        return b"\0" + value[1:].encode()
    if value.startswith("/"):
        return value
    log.warning("NOTIFY_SOCKET=%r is neither a path nor an abstract socket: not notifying systemd", value)
    return None
