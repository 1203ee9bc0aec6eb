"""A junk flood from its own process (as an attacker would send it): the 29 malformed payload kinds and
parseable MOVE_JOINTS commands (refused: 6 joints) on ``key`` for ``seconds`` (or until SIGTERM), as fast as it
can, at ``priority`` (a Zenoh priority name; default DATA, as a plain ``session.put``); prints how many it sent.

    python -m tests.hostile.flood <endpoint> <robot> <key> <seconds> [priority]
"""

from __future__ import annotations

import signal
import sys
import threading
import time

import zenoh

from harvest.v1 import arm_pb2
from harvest_core.pubsub import encoding_for
from harvest_core.session import ZenohSettings, open_session

from .payloads import payload_kinds


def main(endpoint: str, robot: str, key: str, seconds: float, priority: str = "DATA") -> int:
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    session = open_session(ZenohSettings(connect=[endpoint]))
    junk = list(payload_kinds(arm_pb2.ArmCommand, robot).values())
    own, other = encoding_for(arm_pb2.ArmCommand), zenoh.Encoding.TEXT_PLAIN
    block = zenoh.CongestionControl.BLOCK
    prio = getattr(zenoh.Priority, priority)
    move = arm_pb2.ArmCommand(type=arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=[0.0] * 6)
    sent = 0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not stop.is_set():
        payload, own_encoding = junk[sent % len(junk)]
        session.put(key, payload, encoding=own if own_encoding else other, congestion_control=block, priority=prio)
        move.command_id = 500_000 + sent
        session.put(key, move.SerializeToString(), encoding=own, congestion_control=block, priority=prio)
        sent += 2
    print(sent, flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4]), *sys.argv[5:6]))
