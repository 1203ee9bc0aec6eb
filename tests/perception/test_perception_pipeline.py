"""The pipelined segmenter (harvest_perception.pipeline): stages overlap on different frames, yet each frame's
masks are exactly the sequential segmenter's (no shared buffers), frames come out in order, a newer frame
supersedes a waiting one, and bad frames or a failing stage cost one frame, not the stream."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from harvest_perception.intake import Rejected
from harvest_perception.pipeline import FramePipeline
from harvest_perception.segment import Segmenter
from tests.helpers import wait_until
from tests.perception.seg_models import synthetic_scene

IMAGES = [synthetic_scene(480, 640, seed=s) for s in range(6)]


class Sink:
    def __init__(self) -> None:
        self.out: list[tuple[int, object, float]] = []
        self.drops: list[tuple[str, str]] = []
        self.lock = threading.Lock()

    def emit(self, frame, result, latency_ms) -> None:
        with self.lock:
            self.out.append((frame, result, latency_ms))

    def drop(self, reason, detail) -> None:
        with self.lock:
            self.drops.append((reason, detail))


def _decode(k: int):
    return IMAGES[k % len(IMAGES)]


def _same(a, b) -> None:
    assert len(a.instances) == len(b.instances) > 0
    for x, y in zip(a.instances, b.instances, strict=True):
        assert x.box == pytest.approx(y.box, abs=1e-4) and x.score == pytest.approx(y.score, abs=1e-6)
        assert (x.mask_x, x.mask_y) == (y.mask_x, y.mask_y) and np.array_equal(x.mask, y.mask)


@pytest.mark.slow  # runs the model on many frames (about 3 s)
def test_overlapping_frames_get_exactly_the_sequential_masks_in_order(model_320):
    seg = Segmenter(model_320, intra_op_threads=1)
    want = [Segmenter(model_320, intra_op_threads=1).run(im) for im in IMAGES]
    sink = Sink()
    with FramePipeline(seg, _decode, sink.emit, sink.drop) as p:
        for k in range(18):
            # two frames inside: one is prepared or finished while the other is in inference (a frame not yet
            # taken by the prepare thread when the next comes is superseded: newest wins, rarely here)
            wait_until(lambda: p.stats.submitted - p.stats.emitted < 2, 30, "room in the pipeline")
            p.submit(k)
        wait_until(lambda: p.idle, 60, "the pipeline to drain")
    emitted = [f for f, _, _ in sink.out]
    assert {r for r, _ in sink.drops} <= {"superseded"} and len(emitted) >= 14
    assert emitted == sorted(emitted) and emitted[-1] == 17, "in submission order, the newest last"
    for k, result, latency_ms in sink.out:
        _same(result, want[k % len(IMAGES)])
        assert latency_ms >= result.timings.total_ms * 0.99
    assert p.stats.emitted + p.stats.superseded == 18


def test_a_burst_keeps_the_newest_and_counts_the_superseded(model_320):
    want = [Segmenter(model_320, intra_op_threads=1).run(im) for im in IMAGES]
    sink = Sink()
    with FramePipeline(Segmenter(model_320, intra_op_threads=1), _decode, sink.emit, sink.drop) as p:
        for k in range(40):
            p.submit(k)
        wait_until(lambda: p.idle, 60, "the pipeline to drain")
    emitted = [f for f, _, _ in sink.out]
    assert emitted == sorted(emitted) and emitted[-1] == 39, "the newest frame always comes out"
    assert p.stats.superseded == 40 - len(emitted) > 0
    assert {r for r, _ in sink.drops} == {"superseded"}
    for k, result, _ in sink.out:  # every letterbox of the pool in use at once, still no frame sees another's
        _same(result, want[k % len(IMAGES)])


def test_rejected_and_failing_frames_cost_one_frame_each(model_320):
    seg = Segmenter(model_320, intra_op_threads=1)
    sink = Sink()

    def decode(k):
        if k == 1:
            return Rejected("wrong_size", "frame 1 is 2x2")
        if k == 2:
            raise RuntimeError("decoder bug")
        if k == 3:
            return np.zeros((10, 10), np.uint8)  # not HxWx3: the letterbox refuses it
        return IMAGES[0]

    with FramePipeline(seg, decode, sink.emit, sink.drop) as p:
        for k in range(6):
            p.submit(k)
            wait_until(lambda: p.idle, 30, "each frame through")
        assert p.alive
    assert [f for f, _, _ in sink.out] == [0, 4, 5]
    assert [r for r, _ in sink.drops] == ["wrong_size", "handler_error", "inference_error"]
    assert p.stats.dropped == {"wrong_size": 1, "handler_error": 1, "inference_error": 1}


def test_a_failing_publish_is_counted_and_the_next_frame_comes_out(model_320):
    sink = Sink()
    calls = []

    def emit(frame, result, latency_ms):
        calls.append(frame)
        if frame == 0:
            raise ConnectionError("publish failed")
        sink.emit(frame, result, latency_ms)

    with FramePipeline(Segmenter(model_320, intra_op_threads=1), _decode, emit, sink.drop) as p:
        for k in range(2):
            p.submit(k)
            wait_until(lambda: p.idle, 30, "each frame through")
    assert calls == [0, 1] and [f for f, _, _ in sink.out] == [1]
    assert p.stats.dropped == {"inference_error": 1}


def test_stop_returns_with_frames_inside(model_320):
    p = FramePipeline(Segmenter(model_320, intra_op_threads=1), _decode, lambda *a: time.sleep(0.5)).start()
    for k in range(5):
        p.submit(k)
    t0 = time.monotonic()
    p.stop()
    assert time.monotonic() - t0 < 5 and not p.alive
