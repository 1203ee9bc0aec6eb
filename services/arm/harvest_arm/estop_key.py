"""E-stop from the service's terminal: one key (default ``e``) latches the e-stop. Only when stdin is a TTY;
the terminal is put in cbreak mode (no Enter needed) and restored on exit."""

from __future__ import annotations

import logging
import os
import select
import sys
import threading
from collections.abc import Callable

log = logging.getLogger(__name__)


class EStopKey:
    def __init__(
        self, key: str, on_press: Callable[[str], None], stop_event: threading.Event, fd: int | None = None
    ) -> None:
        self.key = key
        self.on_press = on_press
        self.stop_event = stop_event
        self.fd = fd
        self._thread: threading.Thread | None = None
        self._saved: list | None = None

    def start(self) -> bool:
        if not self.key:
            return False
        if self.fd is None:
            try:
                self.fd = sys.stdin.fileno()
            except (AttributeError, OSError, ValueError):  # no real stdin (daemon, test runner)
                return False
        if not os.isatty(self.fd):
            return False
        import termios
        import tty

        self._saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        self._thread = threading.Thread(target=self._loop, name="estop-key", daemon=True)
        self._thread.start()
        log.info("press '%s' in this terminal for an e-stop", self.key)
        return True

    def _loop(self) -> None:
        fd = self.fd
        assert fd is not None  # set by start() before the thread runs
        while not self.stop_event.is_set():
            ready, _, _ = select.select([fd], [], [], 0.05)
            if ready:
                ch = os.read(fd, 1).decode(errors="ignore")
                if ch == self.key:
                    self.on_press(f"key '{self.key}' pressed on the service terminal")

    def close(self) -> None:
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._saved is not None and self.fd is not None:
            import termios

            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None
