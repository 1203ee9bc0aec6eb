"""Two robots and an edge box, each with its own router, joined with `harvest router --connect` (issue 36).

Three routers on loopback: robot A's and robot B's dial the edge box's, A's through a TCP relay that the test
cuts (SIGKILL: both ends see the link drop) and restores. One shared perception on the edge box serves both
robots' cameras (`camera_ids`). While A's link is cut, B's masks keep flowing; once it is back, A's router
redials on its own and A's masks resume: the time is logged (docs/fleet.md). Before: `harvest router` could
not dial another router, so there was no such network. The netns version with TLS and the ACL is not built.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from harvest.v1 import camera_pb2, perception_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.keys import Delivery, stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from harvest_core.session import ZenohSettings, open_session
from tests.conftest import HARVEST, spawn
from tests.helpers import free_port, stop_processes, wait_alive, wait_until

pytestmark = pytest.mark.integration
log = logging.getLogger(__name__)
RELAY = str(Path(__file__).with_name("delay_proxy.py"))


def _relay(port: int, target: int):
    proc = spawn(sys.executable, RELAY, "127.0.0.1", str(port), "127.0.0.1", str(target), "0")
    assert proc.stdout.readline().strip() == "listening"
    return proc


def test_a_cut_link_stops_one_robots_masks_only_and_they_resume_when_it_returns():
    pe, pa, pb, prelay = (free_port() for _ in range(4))
    edge, ra, rb = (f"tcp/127.0.0.1:{p}" for p in (pe, pa, pb))
    procs = [spawn(HARVEST, "router", "-l", edge)]
    relay = _relay(prelay, pe)
    procs += [
        spawn(HARVEST, "router", "-l", ra, "--connect", f"tcp/127.0.0.1:{prelay}"),
        spawn(HARVEST, "router", "-l", rb, "--connect", edge),
    ]
    sessions = []
    stop = threading.Event()
    got: dict[str, list[float]] = {"ra": [], "rb": []}
    try:
        # the edge box's shared perception: both robots' cameras
        procs.append(
            spawn(HARVEST, "run", "perception", "-e", edge, "--robot", "edge", "--backend", "onnxruntime",
                  "--threads", "1", "--set", "input_size=320", "--set", "camera_ids=ra/wrist,rb/wrist")
        )  # fmt: skip
        a, b = (open_session(ZenohSettings(connect=[ep]), wait_s=30) for ep in (ra, rb))
        sessions = [a, b]
        admin = open_session(ZenohSettings(connect=[edge]), wait_s=30)
        sessions.append(admin)
        wait_alive(admin, "edge", "perception", timeout=120, proc=procs[-1])
        subs = [
            TypedSubscriber(
                s, stream("masks").key(r), perception_pb2.InstanceMasks, Delivery.RELIABLE,
                on_message=lambda _i, r=r: got[r].append(time.monotonic()),
            )
            for s, r in ((a, "ra"), (b, "rb"))
        ]  # fmt: skip
        rgb = np.random.default_rng(0).integers(0, 255, (240, 320, 3), dtype=np.uint8)
        intr = intrinsics_msg(320, 240, 300.0, 300.0, 160, 120)

        def camera(session, robot: str) -> None:
            pub = TypedPublisher(session, stream("rgbd").key(robot, "wrist"), camera_pb2.RgbdFrame, Delivery.LATEST)
            n = 0
            while not stop.wait(0.25):
                n += 1
                depth = np.full((240, 320), 800, np.uint16)
                pub.put(
                    encode_rgbd(rgb, depth, intr, stamp_ns=time.time_ns(), seq=n, robot_id=robot, camera_id="wrist")
                )
            pub.close()

        cams = [threading.Thread(target=camera, args=(s, r), daemon=True) for s, r in ((a, "ra"), (b, "rb"))]
        for th in cams:
            th.start()
        wait_until(lambda: got["ra"] and got["rb"], 120, "masks for both robots across the routers")
        relay.kill()  # the link between robot A and the edge box is cut
        relay.wait(10)
        cut = time.monotonic()
        stop.wait(6.0)  # the outage: a measurement window, not a synchronisation
        restored = time.monotonic()
        b_during = [t for t in got["rb"] if cut + 1.0 < t < restored]
        a_during = [t for t in got["ra"] if cut + 1.0 < t < restored]
        relay = _relay(prelay, pe)
        t_back = wait_until(lambda: [t for t in got["ra"] if t > restored], 60, "robot A's masks again")[0]
        resumed_s = t_back - restored
        log.info(
            "link A-edge cut for %.1f s: B got %d masks meanwhile, A %d; A's masks resumed %.2f s after the link "
            "returned", restored - cut, len(b_during), len(a_during), resumed_s,
        )  # fmt: skip
        assert len(b_during) >= 2, f"robot B got {len(b_during)} masks while A's link was cut"
        assert not a_during, f"robot A got {len(a_during)} masks through a cut link"
        assert resumed_s < 15.0
        for s in subs:
            s.close()
    finally:
        stop.set()
        for s in sessions:
            s.close()
        stop_processes([*procs, relay])
