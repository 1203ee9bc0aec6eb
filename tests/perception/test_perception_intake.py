"""Frame intake (size and codec checks, seq-gap accounting) and the InstanceMasks encoding."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.v1 import camera_pb2, perception_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.masks import decode_mask
from harvest_perception.intake import FrameIntake, Rejected, SeqTracker
from harvest_perception.segment import Instance, Timings, to_message


def _frame(h=48, w=64, codec="rgb8", seq=0) -> camera_pb2.RgbdFrame:
    rgb = np.random.default_rng(seq).integers(0, 255, (h, w, 3), dtype=np.uint8)
    return encode_rgbd(
        rgb, np.zeros((h, w), np.uint16), intrinsics_msg(w, h, 50, 50, w / 2, h / 2), 5, seq, "r", rgb_codec=codec
    )


def test_good_frames_decode():
    assert FrameIntake().rgb(_frame()).shape == (48, 64, 3)
    assert FrameIntake((48, 64)).rgb(_frame(codec="png")).shape == (48, 64, 3)


@pytest.mark.parametrize(
    ("mutate", "reason", "detail"),
    [
        (lambda f: setattr(f, "rgb", f.rgb[:-3]), "wrong_size", "rgb8 payload is"),
        (lambda f: setattr(f, "width", 0), "wrong_size", "declares 0x48"),
        (lambda f: f.intrinsics.__setattr__("width", 32), "wrong_size", "intrinsics are 32x48"),
        (lambda f: setattr(f, "rgb_encoding", camera_pb2.RGB_ENCODING_UNSPECIFIED), "undecodable", "unsupported"),
    ],
)
def test_bad_frames_are_rejected_with_a_reason(mutate, reason, detail):
    frame = _frame()
    mutate(frame)
    out = FrameIntake().rgb(frame)
    assert isinstance(out, Rejected) and out.reason == reason and detail in out.detail


def test_expected_size_and_pixel_limit():
    assert FrameIntake((480, 640)).rgb(_frame()).reason == "wrong_size"
    assert "over 100 pixels" in FrameIntake(max_pixels=100).rgb(_frame()).detail
    jpeg = _frame(codec="jpeg")
    jpeg.rgb = b"\xff\xd8garbage"
    assert FrameIntake().rgb(jpeg).reason == "undecodable"


def test_seq_gaps_and_restarts():
    t = SeqTracker()
    for s in (5, 6, 9, 10, 2, 3):
        t.update(s)
    assert (t.gap_frames, t.restarts, t.last_seq) == (2, 1, 3)


@pytest.mark.parametrize("codec", [perception_pb2.MASK_CODEC_BITPACK, perception_pb2.MASK_CODEC_RLE])
def test_instance_masks_round_trip(codec):
    mask = np.zeros((7, 9), bool)
    mask[1:5, 2:8] = True
    inst = Instance((10.2, 20.0, 19.0, 27.0), 0.9, 0, "orange", 11, 20, mask)
    msg = to_message(
        [inst], (40, 50), "m1", Timings(1.0, 2.0, 3.0), codec, stamp_ns=9, seq=4, frame_id="cam", camera_id="c"
    )
    msg = perception_pb2.InstanceMasks.FromString(msg.SerializeToString())
    (m,) = msg.instances
    assert (m.class_name, m.amodal_mask.x, m.amodal_mask.y, m.amodal_mask.width, m.amodal_mask.height) == (
        "orange",
        11,
        20,
        9,
        7,
    )
    np.testing.assert_array_equal(decode_mask(m.amodal_mask, 40, 50), inst.full_mask(40, 50))
    assert msg.timings.total_ms == pytest.approx(6.0) and (msg.header.seq, msg.header.stamp_ns) == (4, 9)


def test_a_half_set_intrinsics_size_disagrees_and_is_refused_before_decoding():
    """Intrinsics of width 0 and height 16 on a 64 x 48 frame passed: only a fully set size was compared."""
    for w, h in ((0, 16), (64, 0), (0, 48)):
        frame = _frame()
        frame.intrinsics.width, frame.intrinsics.height = w, h
        frame.rgb = b""  # would not decode: refused by its size first
        out = FrameIntake().rgb(frame)
        assert isinstance(out, Rejected) and out.reason == "wrong_size" and f"intrinsics are {w}x{h}" in out.detail


def test_a_frame_whose_decoding_ran_past_the_budget_is_abandoned_before_inference():
    now = [0.0]

    def clock() -> float:  # each reading: 0.3 s of work
        now[0] += 0.3
        return now[0]

    out = FrameIntake(budget_s=0.2, clock=clock).rgb(_frame())
    assert isinstance(out, Rejected) and out.reason == "over_budget" and "budget 0.2 s" in out.detail
    assert FrameIntake(budget_s=1.0, clock=clock).rgb(_frame()).shape == (48, 64, 3)
    assert FrameIntake(clock=clock).rgb(_frame()).shape == (48, 64, 3)  # no budget: none checked


def test_the_oracle_refuses_a_ground_truth_message_over_max_det_whole():
    from harvest_perception.oracle import refusal

    msg = perception_pb2.InstanceMasks()
    msg.instances.extend([perception_pb2.InstanceMask(score=1.0)] * 301)
    assert refusal(msg, 300) == "too_many_instances"
    del msg.instances[300:]
    assert refusal(msg, 300) is None
