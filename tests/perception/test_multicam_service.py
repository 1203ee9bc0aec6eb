"""One perception service, many cameras, over a real Zenoh router (issue 36): masks to each robot's key, the
cameras served in turn, per-camera counters and latency in health, a second service on a served camera refused.

Before: ``camera_ids`` did not exist; one service served the single ``camera_id`` of its own robot, and a second
service on the same camera started without a word (two mask streams for one camera).
"""

from __future__ import annotations

import logging
import threading

import numpy as np
import pytest

from harvest.v1 import camera_pb2, health_pb2, perception_pb2
from harvest_core import keys
from harvest_core.cli import main as harvest_main
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.keys import Delivery
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from harvest_core.service import run_service
from harvest_core.session import ZenohSettings
from harvest_perception.config import PerceptionConfig
from harvest_perception.service import SPEC
from tests.helpers import query_health, wait_until
from tests.perception.seg_models import synthetic_scene

pytestmark = pytest.mark.slow
OWN = "mc0"
CAMS = [(OWN, "wrist"), ("mc1", "wrist"), ("mc2", "head")]  # the last one reached through a key expression


def _frame(robot: str, camera: str, seq: int) -> camera_pb2.RgbdFrame:
    rgb = synthetic_scene(240, 320, seed=seq % 5)
    depth = np.full((240, 320), 800, np.uint16)
    intr = intrinsics_msg(320, 240, 300.0, 300.0, 160, 120)
    return encode_rgbd(rgb, depth, intr, stamp_ns=1_000_000 + seq, seq=seq, robot_id=robot, camera_id=camera)


class Service:
    def __init__(self, cfg: PerceptionConfig) -> None:
        self.cfg, self.stop, self.error = cfg, threading.Event(), None
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        try:
            run_service(SPEC, self.cfg, stop_event=self.stop)
        except BaseException as exc:
            self.error = exc

    def close(self):
        self.stop.set()
        self.thread.join(timeout=15)
        assert not self.thread.is_alive()


@pytest.fixture
def multicam(router_endpoint, client_session, model_320):
    cfg = PerceptionConfig(
        robot_id=OWN,
        model=str(model_320),
        backend="onnxruntime",
        intra_op_threads=1,
        health_period_s=0.5,
        camera_ids=["wrist", "mc1/wrist", "harvest/mc2/camera/*/rgbd"],
        zenoh=ZenohSettings(connect=[router_endpoint]),
    )
    svc = Service(cfg)
    svc.thread.start()
    wait_until(
        lambda: (h := query_health(client_session, OWN, "perception")) and h.state == health_pb2.HEALTH_OK,
        60,
        "the multi-camera service to be OK",
    )
    yield svc
    svc.close()


def test_each_robots_masks_go_to_its_own_key_and_a_flooding_camera_gets_its_share(multicam, client_session):
    pubs = {
        c: TypedPublisher(client_session, keys.stream("rgbd").key(*c), camera_pb2.RgbdFrame, Delivery.LATEST)
        for c in CAMS
    }
    got: dict[str, list] = {r: [] for r, _ in CAMS}
    subs = [
        TypedSubscriber(
            client_session,
            keys.stream("masks").key(r),
            perception_pb2.InstanceMasks,
            Delivery.RELIABLE,
            on_message=lambda item, r=r: got[r].append(item.message),
        )
        for r, _ in CAMS
    ]
    try:
        seq = 0
        flooder = CAMS[0]

        def sent_until_each_has(n: int) -> bool:
            nonlocal seq
            seq += 1
            for _ in range(8):  # the own camera floods: 8 frames for every one of the others
                pubs[flooder].put(_frame(*flooder, seq))
            for c in CAMS[1:]:
                pubs[c].put(_frame(*c, seq))
            return all(len(v) >= n for v in got.values())

        wait_until(lambda: sent_until_each_has(6), 120, "masks for every camera", poll=0.05)
        for robot, camera in CAMS:
            assert all(m.header.robot_id == robot and m.camera_id == camera for m in got[robot])
            outs = [m.output_seq for m in got[robot]]
            assert outs == sorted(outs)
        counts = {r: len(v) for r, v in got.items()}
        # The flooder sends 8x the frames and is served in turn (tests/perception/test_cameras.py checks the turns
        # exactly). The service never idles while a frame waits, so the flooder also takes the turns the others
        # leave unused between two of their frames (9 masks against 6 and 6 in one run): a share bounded well below
        # its 8x, never the others' frames.
        assert counts[flooder[0]] <= 2 * max(counts[r] for r, _ in CAMS[1:]) + 2, counts
        health = wait_until(
            lambda: (h := query_health(client_session, OWN, "perception")) and "camera:mc2/head" in h.info and h,
            10,
            "per-camera info",
        )
        assert health.info["cameras"] == "mc0/wrist, mc1/wrist, mc2/*"
        for robot, camera in CAMS:
            assert (
                "masks " in health.info[f"camera:{robot}/{camera}"] and "p99" in health.info[f"camera:{robot}/{camera}"]
            )
        streams = {s.key: s for s in health.streams}
        flood = streams[keys.stream("rgbd").key(*flooder)]
        assert flood.received > 0 and flood.drop_reasons.get("superseded", 0) > 0
        assert streams["harvest/mc2/camera/head/rgbd"].received > 0  # per camera under the key expression too
    finally:
        for p in pubs.values():
            p.close()
        for s in subs:
            s.close()


def test_a_second_service_on_a_served_camera_is_refused_at_start(multicam, router_endpoint, caplog):
    with caplog.at_level(logging.ERROR):
        rc = harvest_main(
            ["run", "perception", "--backend", "onnxruntime", "-e", router_endpoint, "--robot", "mc1",
             "--threads", "1", "--model", str(multicam.cfg.model)]
        )  # fmt: skip
    assert rc == 2
    assert "camera_ids" in caplog.text and "mc1/wrist" in caplog.text and "already serves" in caplog.text


def test_a_bad_camera_id_is_refused_at_start(router_endpoint, caplog):
    with caplog.at_level(logging.ERROR):
        rc = harvest_main(["run", "perception", "-e", router_endpoint, "--set", "camera_ids=wrist,mc1/wr*st"])
    assert rc == 2 and "camera_ids" in caplog.text and "wr*st" in caplog.text
