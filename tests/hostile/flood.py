"""A junk flood from its own process (as an attacker would send it): the 29 malformed payload kinds and
parseable MOVE_JOINTS commands (refused: 6 joints) on ``key`` for ``seconds``; prints how many it sent.

    python -m tests.hostile.flood <endpoint> <robot> <key> <seconds>
"""

from __future__ import annotations

import sys
import time

import zenoh

from harvest.v1 import arm_pb2
from harvest_core.pubsub import encoding_for
from harvest_core.session import ZenohSettings, open_session

from .payloads import payload_kinds


def main(endpoint: str, robot: str, key: str, seconds: float) -> int:
    session = open_session(ZenohSettings(connect=[endpoint]))
    junk = list(payload_kinds(arm_pb2.ArmCommand, robot).values())
    own, other = encoding_for(arm_pb2.ArmCommand), zenoh.Encoding.TEXT_PLAIN
    block = zenoh.CongestionControl.BLOCK
    move = arm_pb2.ArmCommand(type=arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=[0.0] * 6)
    sent = 0
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        payload, own_encoding = junk[sent % len(junk)]
        session.put(key, payload, encoding=own if own_encoding else other, congestion_control=block)
        move.command_id = 500_000 + sent
        session.put(key, move.SerializeToString(), encoding=own, congestion_control=block)
        sent += 2
    print(sent, flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])))
