"""``python -m harvest_bringup.wait_listening HOST:PORT TIMEOUT_S -- CMD...``: run CMD once a TCP server listens
on HOST:PORT (a launch manifest's process that needs a server started beside it, e.g. the arm on franky-sim).

Listening is read without connecting (a libfranka server serves one client): the port cannot be bound on HOST
while a server holds it. After TIMEOUT_S it exits 1 saying so; the launcher then reports the process dead.
"""

from __future__ import annotations

import os
import socket
import sys
import time


def listening(host: str, port: int) -> bool:
    with socket.socket() as s:
        try:
            s.bind((host, port))
        except OSError:
            return True
    return False


def main(argv: list[str]) -> int:
    if len(argv) < 4 or argv[2] != "--":
        print("usage: python -m harvest_bringup.wait_listening HOST:PORT TIMEOUT_S -- CMD...", file=sys.stderr)
        return 2
    host, _, port = argv[0].rpartition(":")
    deadline = time.monotonic() + float(argv[1])
    while not listening(host, int(port)):
        if time.monotonic() > deadline:
            print(f"nothing listens on {argv[0]} after {argv[1]} s", file=sys.stderr)
            return 1
        time.sleep(0.2)
    cmd = argv[3:]
    if cmd[0] == "harvest":  # the one beside this interpreter, as the launcher resolves it
        beside = os.path.join(os.path.dirname(sys.executable), "harvest")
        cmd[0] = beside if os.path.exists(beside) else cmd[0]
    os.execvp(cmd[0], cmd)
    return 0  # not reached


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
