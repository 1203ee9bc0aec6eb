"""The frame processor (harvest_perception.processor), without Zenoh: the sequential and the pipelined path decode,
size, segment and account for a frame alike, the input size from the depth included."""

from __future__ import annotations

import threading

import numpy as np

from harvest.v1 import camera_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.stats import StreamCounters
from harvest_perception.input_size import InputSizer
from harvest_perception.intake import FrameIntake
from harvest_perception.pipeline import FramePipeline
from harvest_perception.preprocess import Letterbox
from harvest_perception.processor import Decoded, FrameProcessor
from harvest_perception.segment import Inferred, Prepared, SegmentResult, Timings
from tests.helpers import wait_until


class _Info:
    model_id = "fake"
    input_dtype = np.dtype(np.float32)

    def input_hw_for(self, size: int) -> tuple[int, int]:
        return (size, size) if size else (320, 320)


class FakeSegmenter:
    """The Segmenter's stages with no model: records the input size each frame ran at; no instances."""

    def __init__(self, fail_on_run: bool = False) -> None:
        self.info, self.input_hw = _Info(), (320, 320)
        self.sizes: list[int] = []
        self.fail_on_run = fail_on_run
        self.lock = threading.Lock()

    def prepare(self, rgb, letterbox=None, input_size=None) -> Prepared:
        lb = letterbox or Letterbox(self.info.input_hw_for(input_size or 0), np.float32)
        x, geometry = lb(rgb)
        return Prepared(x, geometry, lb, 0.0)

    def infer(self, prepared: Prepared, copy: bool = False) -> Inferred:
        with self.lock:
            self.sizes.append(int(prepared.x.shape[-1]))
        return Inferred(prepared.geometry, np.zeros((1, 37, 0), np.float32), np.zeros((1, 32, 8, 8)), 0.0, 2.0)

    def finish(self, inferred: Inferred) -> SegmentResult:
        return SegmentResult([], Timings(0.0, 2.0, 0.0), inferred.geometry.src_hw)

    def run(self, rgb, input_size=None) -> SegmentResult:
        if self.fail_on_run:
            raise RuntimeError("the runtime failed")
        return self.finish(self.infer(self.prepare(rgb, input_size=input_size)))


def _frame(seq: int, depth_mm: int = 800, h: int = 120, w: int = 160, intr_w: int | None = None):
    rgb = np.full((h, w, 3), 90, np.uint8)
    depth = np.full((h, w), depth_mm, np.uint16)
    intr = intrinsics_msg(intr_w or w, h, 500.0, 500.0, w / 2, h / 2)
    return encode_rgbd(rgb, depth, intr, stamp_ns=1000 + seq, seq=seq, robot_id="r", camera_id="wrist")


def _processor(seg, sizer=None, budget_s=None, clock=None):
    out: list = []
    counters = StreamCounters("harvest/r/camera/wrist/rgbd")
    warned: list[str] = []
    kw = {"clock": clock} if clock else {}
    p = FrameProcessor(
        seg,
        FrameIntake(None, 4096 * 4096, budget_s, **kw),
        counters,
        out.append,
        robot_id="r",
        camera_id="wrist",
        codec=1,
        sizer=sizer,
        warn=lambda msg, *a: warned.append(msg % a),
        **kw,
    )
    return p, out, counters, warned


def _sizer() -> InputSizer:
    # fruit 0.07 m at 0.2 m, fx 500: 175 px of a 160 px wide frame: far more than 64 px at any size -> min size
    return InputSizer(320, 128, 64.0, 0.07)


def test_the_sequential_path_publishes_one_message_per_frame_with_its_header():
    p, out, counters, _ = _processor(FakeSegmenter())
    for seq in (3, 4, 7):
        p.process(_frame(seq))
    assert [m.header.seq for m in out] == [3, 4, 7]
    assert [m.output_seq for m in out] == [0, 1, 2]
    assert out[0].header.stamp_ns == 1003 and out[0].camera_id == "wrist"
    assert counters.processed == 3
    assert p.info["frames_lost_upstream"] == "2" and p.info["source_restarts"] == "0"
    assert "latency_ms_mean_last100" in p.info and p.info["inference_ms_mean_last100"] == "2.0"


def test_a_bad_frame_is_counted_and_reported_not_segmented():
    seg = FakeSegmenter()
    p, out, counters, warned = _processor(seg)
    p.process(_frame(1, intr_w=200))  # its intrinsics disagree with its size
    assert out == [] and seg.sizes == []
    assert counters.drop_reasons == {"wrong_size": 1}
    assert warned and "wrong_size" in warned[0]


def test_a_failing_model_costs_one_frame():
    p, out, counters, _ = _processor(FakeSegmenter(fail_on_run=True))
    p.process(_frame(1))
    assert out == [] and counters.drop_reasons == {"inference_error": 1}


def test_a_decoder_bug_is_a_handler_error():
    p, out, counters, _ = _processor(FakeSegmenter())
    bad = camera_pb2.RgbdFrame()
    bad.header.seq = 1

    def broken(frame):
        raise AttributeError("a bug")

    p.intake.rgb = broken  # type: ignore[method-assign]
    p.process(bad)
    assert out == [] and counters.drop_reasons == {"handler_error": 1}


def test_decode_gives_the_input_size_from_the_depth():
    p, _, _, warned = _processor(FakeSegmenter(), sizer=_sizer())
    near = p.decode(_frame(1, depth_mm=200))
    assert isinstance(near, Decoded) and near.input_size == 128
    assert p.info["input_sizes"] == "128:1"
    no_depth = _frame(2)
    no_depth.depth = b"\x00"  # undecodable depth: the default size, reported
    got = p.decode(no_depth)
    assert isinstance(got, Decoded) and got.input_size is None and warned


def test_without_a_sizer_a_frame_runs_at_the_default_size():
    got = _processor(FakeSegmenter())[0].decode(_frame(1, depth_mm=200))
    assert isinstance(got, Decoded) and got.input_size is None


def test_decoding_and_sizing_share_one_budget():
    t = iter([0.0, 0.0, 0.01, 5.0])  # t0, the intake's start and end, then the sizing's end
    p, out, counters, _ = _processor(FakeSegmenter(), sizer=_sizer(), budget_s=1.0, clock=lambda: next(t))
    p.process(_frame(1, depth_mm=200))
    assert out == [] and counters.drop_reasons == {"over_budget": 1}


def test_both_paths_run_a_frame_at_the_input_size_from_its_depth():
    frames = [_frame(1, depth_mm=200), _frame(2, depth_mm=5000), _frame(3, depth_mm=200)]
    sequential = FakeSegmenter()
    p, seq_out, _, _ = _processor(sequential, sizer=_sizer())
    for f in frames:
        p.process(f)
    pipelined = FakeSegmenter()
    q, pipe_out, counters, _ = _processor(pipelined, sizer=_sizer())
    with FramePipeline(pipelined, q.decode, q.emit, q.drop) as pipe:
        for k, f in enumerate(frames):
            pipe.submit(f)
            wait_until(lambda k=k: pipe.stats.emitted == k + 1, 30, "the frame through the pipeline")
    assert sequential.sizes == pipelined.sizes == [128, 320, 128]
    assert [m.header.seq for m in pipe_out] == [m.header.seq for m in seq_out] == [1, 2, 3]
    assert q.info["input_sizes"] == p.info["input_sizes"] == "128:2 320:1"
    assert counters.processed == 3
