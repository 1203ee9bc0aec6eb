"""A flood of tiny, valid RgbdFrames from its own process (as an attacker would send it): ``size`` x ``size`` pixels,
intrinsics that agree, a depth of 0.5 m, a new seq each and a stamp that moves on from ``stamp_ns`` with the
wall clock, on ``key`` for ``seconds``, as fast as the link takes them; prints how many it sent.

    python -m tests.hostile.frame_flood <endpoint> <robot> <key> <camera_id> <stamp_ns> <seconds> [size]
"""

from __future__ import annotations

import sys
import time

import numpy as np
import zenoh

from harvest.v1 import camera_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.pubsub import encoding_for
from harvest_core.session import ZenohSettings, open_session


def tiny_frame(robot: str, camera_id: str, seq: int, stamp_ns: int, size: int = 2) -> camera_pb2.RgbdFrame:
    intr = intrinsics_msg(size, size, 2.0, 2.0, (size - 1) / 2, (size - 1) / 2)
    rgb = np.zeros((size, size, 3), np.uint8)
    return encode_rgbd(rgb, np.full((size, size), 500, np.uint16), intr, stamp_ns, seq, robot, camera_id)


def main(endpoint: str, robot: str, key: str, camera_id: str, stamp_ns: int, seconds: float, size: int = 2) -> int:
    session = open_session(ZenohSettings(connect=[endpoint]))
    enc = encoding_for(camera_pb2.RgbdFrame)
    frame = tiny_frame(robot, camera_id, 0, stamp_ns, size)
    sent = 0
    t0 = time.monotonic()
    deadline = t0 + seconds
    while (now := time.monotonic()) < deadline:
        frame.header.seq = 1_000_000 + sent
        frame.header.stamp_ns = stamp_ns + int((now - t0) * 1e9)
        session.put(key, frame.SerializeToString(), encoding=enc, congestion_control=zenoh.CongestionControl.BLOCK)
        sent += 1
    print(sent, flush=True)
    session.close()
    return 0


if __name__ == "__main__":
    a = sys.argv[1:]
    sys.exit(main(a[0], a[1], a[2], a[3], int(a[4]), float(a[5]), *(int(v) for v in a[6:7])))
