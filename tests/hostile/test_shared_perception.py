"""The per-camera isolation attack, extended to N cameras of N robots on one shared perception service (issue 36).

One `harvest run perception` process on the hostile stack's router serves four robots' cameras (`camera_ids`).
Camera 1 floods: tiny frames, malformed payloads and real frames as fast as the link takes them; cameras 2-4
send real frames at 3 Hz. Before: one service served one camera, so a shared service did not exist; now the
flooder is served only in its turn, its junk is counted on its own key, and the others' masks keep flowing to
their own robots' keys.
"""

from __future__ import annotations

import logging
import subprocess
import threading
import time

import numpy as np
import zenoh

from harvest.v1 import camera_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.keys import stream
from harvest_core.pubsub import TypedSubscriber, encoding_for
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import query_health, stop_processes, wait_alive, wait_until

log = logging.getLogger(__name__)
EDGE = "hedge"
ROBOTS = ["hs1", "hs2", "hs3", "hs4"]  # hs1 floods


def _frame(robot: str, seq: int) -> bytes:
    rng = np.random.default_rng(seq)
    rgb = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    depth = np.full((240, 320), 800, np.uint16)
    intr = intrinsics_msg(320, 240, 300.0, 300.0, 160, 120)
    msg = encode_rgbd(rgb, depth, intr, stamp_ns=time.time_ns(), seq=seq, robot_id=robot, camera_id="wrist")
    return msg.SerializeToString()


def test_a_flooding_camera_on_a_shared_perception_leaves_the_other_robots_their_share(stack, tmp_path):
    cams = ",".join(f"{r}/wrist" for r in ROBOTS)
    out = open(tmp_path / "edge-perception.log", "w")  # a file, never a pipe (a flood of warnings)
    proc = subprocess.Popen(
        [HARVEST, "run", "perception", "--robot", EDGE, "--threads", "1", "--backend", "onnxruntime",
         "--set", f"camera_ids={cams}", "--set", "health_period_s=0.5", "--connect", stack.endpoint],
        env=subprocess_env(), stdout=out, stderr=out, text=True,
    )  # fmt: skip
    got: dict[str, int] = dict.fromkeys(ROBOTS, 0)
    wrong: list[str] = []

    def on_masks(item, robot: str) -> None:
        if item.message.header.robot_id != robot:
            wrong.append(f"{robot}: {item.message.header.robot_id}")
        got[robot] += 1

    ms = stream("masks")
    subs = [
        TypedSubscriber(stack.session, ms.key(r), ms.message, ms.delivery, on_message=lambda i, r=r: on_masks(i, r))
        for r in ROBOTS
    ]
    stop = threading.Event()
    enc = encoding_for(camera_pb2.RgbdFrame)

    def flood() -> None:
        key, n = stream("rgbd").key("hs1", "wrist"), 0
        tiny = camera_pb2.RgbdFrame(height=2, width=2, rgb=b"\0" * 12, camera_id="wrist")
        while not stop.is_set():
            n += 1
            tiny.header.seq = n
            for payload in (tiny.SerializeToString(), b"\xff" * 64, _frame("hs1", n)):
                stack.session.put(key, payload, encoding=enc, congestion_control=zenoh.CongestionControl.DROP)

    def camera(robot: str) -> None:
        key, n = stream("rgbd").key(robot, "wrist"), 0
        while not stop.wait(1 / 3):
            n += 1
            stack.session.put(key, _frame(robot, n), encoding=enc)

    threads = [threading.Thread(target=flood, daemon=True)]
    threads += [threading.Thread(target=camera, args=(r,), daemon=True) for r in ROBOTS[1:]]
    try:
        wait_alive(stack.session, EDGE, "perception", timeout=120.0, proc=proc)
        for th in threads:
            th.start()
        wait_until(lambda: all(got[r] >= 3 for r in ROBOTS[1:]), 120.0, "masks for every quiet camera", proc=proc)
        snapshot = dict(got)
        health = query_health(stack.session, EDGE, "perception", timeout=3.0)
    finally:
        stop.set()
        for th in threads:
            th.join(10)
        for s in subs:
            s.close()
        stop_processes([proc])
        out.close()
    log.info("shared perception under a flood on hs1: masks per robot %s", snapshot)
    assert not wrong, wrong
    # The cameras are served in turn and the service never idles while a frame waits: the flooder, with ~100x the
    # frames, takes the turns the quiet cameras (3 Hz) leave unused, so its masks may outnumber theirs (7 against
    # 3 in one run) but never at their cost: below, each quiet camera loses at most half its frames.
    assert all(snapshot[r] >= 3 for r in ROBOTS[1:]), snapshot
    assert health is not None
    flood_key = next(s for s in health.streams if s.key == stream("rgbd").key("hs1", "wrist"))
    assert flood_key.malformed > 0 and flood_key.drop_reasons.get("superseded", 0) > 0, flood_key
    for r in ROBOTS[1:]:
        quiet = next(s for s in health.streams if s.key == stream("rgbd").key(r, "wrist"))
        assert quiet.malformed == 0, (r, quiet)
        log.info("%s: %d frames, %s superseded", r, quiet.received, quiet.drop_reasons.get("superseded", 0))
        assert quiet.drop_reasons.get("superseded", 0) * 2 <= quiet.received, (r, quiet)
