"""The perception service over a real Zenoh router: masks per frame, bad frames counted, backpressure, bad models."""

from __future__ import annotations

import logging
import threading

import cv2
import numpy as np
import pytest

from harvest.v1 import camera_pb2, health_pb2, perception_pb2
from harvest_core import keys
from harvest_core.cli import main as harvest_main
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.keys import Delivery
from harvest_core.masks import decode_mask
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from harvest_core.service import run_service
from harvest_core.session import ZenohSettings
from harvest_perception.config import PerceptionConfig
from harvest_perception.segment import Segmenter
from harvest_perception.service import SPEC
from tests.helpers import query_health, wait_until
from tests.perception.seg_models import make_constant_onnx, synthetic_scene

ROBOT = "ptest"
CAMERA = "wrist"
pytestmark = pytest.mark.slow


def _frame(rgb: np.ndarray, seq: int, codec: str = "rgb8") -> camera_pb2.RgbdFrame:
    h, w = rgb.shape[:2]
    depth = np.full((h, w), 800, np.uint16)
    intr = intrinsics_msg(w, h, 500.0, 500.0, w / 2, h / 2)
    return encode_rgbd(
        rgb, depth, intr, stamp_ns=1_000_000 + seq, seq=seq, robot_id=ROBOT, camera_id=CAMERA, rgb_codec=codec
    )


def _health(session) -> health_pb2.Health | None:
    return query_health(session, ROBOT, "perception")


def _rgbd_stats(session) -> health_pb2.StreamStats:
    health = wait_until(lambda: _health(session), 10, "the health reply")
    key = keys.stream("rgbd").key(ROBOT, CAMERA)
    return next(s for s in health.streams if s.key == key)


class Running:
    def __init__(self, session, cfg: PerceptionConfig):
        self.session, self.cfg = session, cfg
        self.stop = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.frames = TypedPublisher(
            session, keys.stream("rgbd").key(ROBOT, CAMERA), camera_pb2.RgbdFrame, Delivery.RELIABLE
        )
        self.masks = TypedSubscriber(
            session, keys.stream("masks").key(ROBOT), perception_pb2.InstanceMasks, Delivery.RELIABLE, capacity=1000
        )

    def _run(self):
        try:
            run_service(SPEC, self.cfg, stop_event=self.stop)
        except BaseException as exc:  # surfaced by the test
            self.error = exc

    def start(self):
        self.thread.start()
        wait_until(lambda: (h := _health(self.session)) and h.state == health_pb2.HEALTH_OK, 30, "the service to be OK")
        return self

    def next_masks(self, timeout: float = 30.0) -> perception_pb2.InstanceMasks:
        item = self.masks.recv(timeout=timeout)
        assert item is not None, f"no masks within {timeout}s (service error: {self.error})"
        return item.message

    def close(self):
        self.stop.set()
        self.thread.join(timeout=15)
        self.frames.close()
        self.masks.close()
        assert not self.thread.is_alive()


@pytest.fixture(params=[True, False], ids=["pipelined", "sequential"])
def service(request, router_endpoint, client_session, model_320):
    cfg = PerceptionConfig(
        pipelined=request.param,
        robot_id=ROBOT,
        model=str(model_320),
        backend="onnxruntime",  # its masks are compared with onnxruntime's Segmenter below
        intra_op_threads=1,
        health_period_s=0.5,
        zenoh=ZenohSettings(connect=[router_endpoint]),
        expected_width=640,
        expected_height=480,
    )
    running = Running(client_session, cfg).start()
    yield running
    running.close()


def test_masks_for_a_frame_carry_its_seq_stamp_and_match_the_segmenter(service, model_320):
    rgb = synthetic_scene(480, 640, seed=3)
    service.frames.put(_frame(rgb, seq=7))
    msg = service.next_masks()
    assert (msg.header.seq, msg.header.stamp_ns, msg.header.frame_id) == (7, 1_000_007, f"{CAMERA}_optical")
    assert (msg.image_width, msg.image_height, msg.camera_id, msg.output_seq) == (640, 480, CAMERA, 0)
    assert msg.model_id == model_320.stem and msg.header.robot_id == ROBOT
    t = msg.timings
    assert t.preprocess_ms > 0 and t.inference_ms > 0 and t.postprocess_ms > 0
    assert t.total_ms == pytest.approx(t.preprocess_ms + t.inference_ms + t.postprocess_ms, rel=1e-5)
    expected = Segmenter(model_320).segment(rgb)
    assert len(msg.instances) == len(expected) > 0
    for got, want in zip(msg.instances, expected, strict=True):
        assert got.score == pytest.approx(want.score, abs=1e-6) and got.class_name == want.class_name
        assert (got.box.x_min, got.box.y_max) == pytest.approx((want.box[0], want.box[3]), abs=1e-3)
        m = got.amodal_mask
        assert m.codec == perception_pb2.MASK_CODEC_BITPACK and (m.x, m.y) == (want.mask_x, want.mask_y)
        np.testing.assert_array_equal(decode_mask(m, 480, 640), want.full_mask(480, 640))
        assert got.occlusion_ratio == -1.0


def test_bad_frames_are_counted_and_the_service_goes_on(service):
    rgb = synthetic_scene(480, 640, seed=4)
    short = _frame(rgb, seq=1)
    short.rgb = short.rgb[:100]  # header says 640x480 rgb8, payload is not
    other_size = _frame(synthetic_scene(240, 320, seed=5), seq=2)  # valid, but not the configured 640x480
    bad_jpeg = _frame(rgb, seq=3, codec="jpeg")
    bad_jpeg.rgb = b"\xff\xd8\xff" + b"\x00" * 64
    sent = 0
    for frame, reason, n in ((short, "wrong_size", 1), (other_size, "wrong_size", 2), (bad_jpeg, "undecodable", 1)):
        service.frames.put(frame)
        sent += 1
        wait_until(
            lambda r=reason, n=n: _rgbd_stats(service.session).drop_reasons.get(r, 0) >= n, 10, f"{reason} counted"
        )
    service.session.put(keys.stream("rgbd").key(ROBOT, CAMERA), b"\x08\x96\x01 not a protobuf \xff\xff")
    wait_until(lambda: _rgbd_stats(service.session).malformed >= 1, 10, "the malformed payload counted")
    service.frames.put(_frame(rgb, seq=4))
    msg = service.next_masks()
    assert msg.header.seq == 4 and len(msg.instances) > 0
    stats = _rgbd_stats(service.session)
    assert dict(stats.drop_reasons) == {"wrong_size": 2, "undecodable": 1, "malformed": 1}
    assert (stats.received, stats.processed, stats.malformed) == (sent + 2, 1, 1)


def test_backpressure_processes_the_newest_and_counts_the_rest(service):
    frames = [_frame(synthetic_scene(480, 640, seed=10 + i % 3), seq=100 + i) for i in range(30)]
    for f in frames:  # far faster than inference
        service.frames.put(f)
    seqs = []
    while not seqs or seqs[-1] != 129:
        seqs.append(service.next_masks().header.seq)
    assert seqs == sorted(seqs) and len(seqs) < 30  # newest first, never a backlog
    stats = wait_until(lambda: (s := _rgbd_stats(service.session)).processed == len(seqs) and s, 10, "stats to settle")
    superseded = stats.drop_reasons.get("superseded", 0)
    assert stats.received == 30 and superseded == 30 - len(seqs) > 0
    assert stats.dropped == superseded
    health = _health(service.session)
    assert health.info["frames_lost_upstream"] == "0"  # every gap in seq is one we superseded ourselves
    assert float(health.info["latency_ms_mean_last100"]) > 0


def test_a_model_that_does_not_fit_is_refused_at_start(router_endpoint, tmp_path, caplog):
    pytest.importorskip("onnx")
    bad = make_constant_onnx(tmp_path / "detect-only.onnx", {"output0": (1, 84, 2100)}, input_shape=(1, 3, 320, 320))
    with caplog.at_level(logging.ERROR):
        rc = harvest_main(["run", "perception", "--model", str(bad), "-e", router_endpoint, "--robot", ROBOT])
    assert rc == 2
    assert "perception failed to start" in caplog.text and "found 1: output0 [1, 84, 2100]" in caplog.text


def test_a_missing_model_is_a_config_error(router_endpoint, tmp_path, caplog):
    with caplog.at_level(logging.ERROR):
        rc = harvest_main(["run", "perception", "--model", str(tmp_path / "none.onnx"), "-e", router_endpoint])
    assert rc == 2 and "config field 'model'" in caplog.text


def test_png_frames_are_decoded(service, model_320):
    rgb = synthetic_scene(480, 640, seed=6)
    frame = _frame(rgb, seq=9, codec="png")  # lossless, so the result equals segmenting rgb
    service.frames.put(frame)
    msg = service.next_masks()
    expected = Segmenter(model_320).segment(rgb)
    assert msg.header.seq == 9 and len(msg.instances) == len(expected) > 0
    for got, want in zip(msg.instances, expected, strict=True):  # the same instances, mask for mask
        assert got.score == pytest.approx(want.score, abs=1e-6)
        assert (got.box.x_min, got.box.y_min, got.box.x_max, got.box.y_max) == pytest.approx(want.box, abs=1e-3)
        np.testing.assert_array_equal(decode_mask(got.amodal_mask, 480, 640), want.full_mask(480, 640))
    assert cv2.imdecode(np.frombuffer(frame.rgb, np.uint8), cv2.IMREAD_COLOR) is not None
