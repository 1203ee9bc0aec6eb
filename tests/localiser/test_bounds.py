"""Bounded work per mask message and per camera (issue 31): instance count, time budget, pending masks, frame size
and camera checks before the cache, the flood of another size on the camera's own key, and the instances' ranges."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.v1 import perception_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_localiser.config import LocaliserConfig
from harvest_localiser.errors import (
    BAD_BOX,
    BAD_OCCLUSION,
    BAD_SCORE,
    OVER_BUDGET,
    PENDING_FULL,
    RATE_LIMITED,
    TOO_MANY_INSTANCES,
    WRONG_CAMERA,
    WRONG_SIZE,
    Rejected,
)
from harvest_localiser.pipeline import LocaliserPipeline

from .synthetic import sphere_scene
from .test_pipeline import MS, STAMP, feed_joints, frame_msg, masks_msg


def tiny_frame(seq: int, stamp_ns: int, camera_id: str = "wrist", size: int = 2):
    """What the flood sends: a consistent, valid 2 x 2 frame (its intrinsics agree) with a new seq."""
    intr = intrinsics_msg(size, size, 2.0, 2.0, 0.5, 0.5)
    rgb = np.zeros((size, size, 3), np.uint8)
    return encode_rgbd(rgb, np.full((size, size), 500, np.uint16), intr, stamp_ns, seq, "panda0", camera_id)


def bomb(n: int, seq: int = 7, stamp_ns: int = STAMP) -> perception_pb2.InstanceMasks:
    """``n`` instances whose masks would not even decode: refusing them must not look at one."""
    msg = perception_pb2.InstanceMasks(camera_id="wrist", image_width=640, image_height=480)
    msg.header.seq, msg.header.stamp_ns = seq, stamp_ns
    inst = perception_pb2.InstanceMask(score=0.9)
    inst.amodal_mask.codec = perception_pb2.MASK_CODEC_RLE
    inst.amodal_mask.width = inst.amodal_mask.height = 20
    inst.amodal_mask.data = b"\x01"
    msg.instances.extend([inst] * n)
    return msg


def test_more_instances_than_max_instances_are_refused_whole_before_any_mask_decodes(kinematics, monkeypatch) -> None:
    """The attack: one InstanceMasks of 200 000 valid 20 x 20 masks blocked the loop for about 8 minutes. (How
    long the refusal takes, against the size of the message: benchmarks/bench_bounds.py.)"""
    from harvest_localiser import localise

    decoded = []
    real_decode = localise.decode_crop
    monkeypatch.setattr(localise, "decode_crop", lambda m: decoded.append(m) or real_decode(m))
    p = LocaliserPipeline(LocaliserConfig(max_instances=300), kinematics)
    s = sphere_scene()
    p.add_frame(frame_msg(s.depth_mm))
    feed_joints(p)
    big = bomb(200_000)
    [out] = p.submit(big, now=0.0)
    assert out.dropped == TOO_MANY_INSTANCES and out.rejects == {TOO_MANY_INSTANCES: 1}  # once, for the message
    assert out.message is None and p.pending == 0
    assert decoded == []  # not one mask of the bomb was decoded
    [out] = p.submit(bomb(300), now=0.0)  # at the bound: localised, each instance for its own reason
    assert out.dropped is None and sum(out.rejects.values()) == 300 and TOO_MANY_INSTANCES not in out.rejects
    assert decoded  # the masks under the bound are decoded: what counts decodes sees them
    [out] = p.submit(masks_msg([s.amodal]), now=0.0)  # the real masks after it go on
    assert len(out.message.targets) == 1


def test_a_message_over_its_time_budget_is_abandoned_and_the_next_goes_on(kinematics) -> None:
    now = [0.0]

    def clock() -> float:  # every reading of the clock is 10 ms of work
        now[0] += 0.01
        return now[0]

    p = LocaliserPipeline(LocaliserConfig(message_budget_s=0.2), kinematics, clock=clock)
    s = sphere_scene()
    p.add_frame(frame_msg(s.depth_mm))
    feed_joints(p)
    [out] = p.submit(masks_msg([s.amodal] * 50), now=0.0)
    assert out.dropped == OVER_BUDGET and out.rejects == {OVER_BUDGET: 1} and out.message is None
    [out] = p.submit(masks_msg([s.amodal] * 3), now=0.0)
    assert out.dropped is None and len(out.message.targets) == 3


def test_the_masks_waiting_for_their_frame_are_bounded(kinematics) -> None:
    p = LocaliserPipeline(LocaliserConfig(max_pending=4), kinematics)
    s = sphere_scene()
    feed_joints(p)
    outs = []
    for k in range(10):  # each refers to a frame newer than any received: it would wait
        outs += p.submit(masks_msg([s.amodal], seq=100 + k, stamp_ns=STAMP + (k + 1) * MS), now=0.0)
    assert p.pending == 4
    assert [o.dropped for o in outs] == [PENDING_FULL] * 6 and all(o.rejects == {PENDING_FULL: 1} for o in outs)


@pytest.mark.parametrize(
    ("cfg", "frame", "reason"),
    [
        ({}, lambda f: f.intrinsics.__setattr__("width", 320), WRONG_SIZE),  # intrinsics 320 wide, frame 640
        ({}, lambda f: (setattr(f, "width", 2), setattr(f, "height", 2)), WRONG_SIZE),
        ({"expected_width": 1280, "expected_height": 720}, lambda f: None, WRONG_SIZE),  # not the camera's size
        ({}, lambda f: setattr(f, "camera_id", "evil"), WRONG_CAMERA),  # another camera on wrist's key
    ],
    ids=["intrinsics-width", "frame-size", "expected-size", "camera-id"],
)
def test_frames_of_the_wrong_size_or_camera_are_refused_before_the_cache(kinematics, cfg, frame, reason) -> None:
    p = LocaliserPipeline(LocaliserConfig(**cfg), kinematics)
    f = frame_msg(sphere_scene().depth_mm)
    frame(f)
    with pytest.raises(Rejected) as exc:
        p.add_frame(f)
    assert exc.value.reason == reason
    assert len(p.frames) == 0


def test_the_configured_camera_size_admits_its_frames_and_refuses_the_flood(kinematics) -> None:
    p = LocaliserPipeline(LocaliserConfig(expected_width=640, expected_height=480), kinematics)
    p.add_frame(frame_msg(sphere_scene().depth_mm))
    with pytest.raises(Rejected) as exc:
        p.add_frame(tiny_frame(8, STAMP + MS))
    assert exc.value.reason == WRONG_SIZE and len(p.frames) == 1


def test_a_flood_of_2x2_frames_on_the_cameras_own_key_leaves_the_targets_flowing(kinematics) -> None:
    """The attack: 2 x 2 RgbdFrames with new seqs at full rate on camera/wrist/rgbd: 0 target sets in 10 s."""
    now = [0.0]
    p = LocaliserPipeline(LocaliserConfig(), kinematics, clock=lambda: now[0])
    s = sphere_scene()
    feed_joints(p)
    p.add_frame(frame_msg(s.depth_mm, seq=6, stamp_ns=STAMP - 33 * MS))
    [out] = p.submit(masks_msg([s.amodal], seq=6, stamp_ns=STAMP - 33 * MS), now=0.0)  # tells the camera's size
    assert len(out.message.targets) == 1
    p.add_frame(frame_msg(s.depth_mm))  # the real frame seq 7, then the flood before its masks arrive
    refused = 0
    for k in range(20_000):
        now[0] = k * 1e-5  # 100 000 frames a second
        try:
            p.add_frame(tiny_frame(1000 + k, STAMP + k * 1000))
        except Rejected as exc:
            assert exc.reason == RATE_LIMITED
            refused += 1
    assert refused > 19_000  # most of the flood is refused before any copy
    [out] = p.submit(masks_msg([s.amodal]), now=0.1)
    assert out.dropped is None and len(out.message.targets) == 1


@pytest.mark.parametrize(
    ("edit", "reason"),
    [
        (lambda i: setattr(i, "score", float("nan")), BAD_SCORE),
        (lambda i: setattr(i, "score", 1.5), BAD_SCORE),
        (lambda i: setattr(i, "score", -0.1), BAD_SCORE),
        (lambda i: setattr(i.box, "x_max", 5000.0), BAD_BOX),
        (lambda i: setattr(i.box, "y_min", float("nan")), BAD_BOX),
        (lambda i: (setattr(i.box, "x_min", 300.0), setattr(i.box, "x_max", 200.0)), BAD_BOX),  # inverted
        (lambda i: setattr(i.box, "x_min", -50.0), BAD_BOX),
        (lambda i: (i.visible_mask.CopyFrom(i.amodal_mask), setattr(i, "occlusion_ratio", 1.7)), BAD_OCCLUSION),
        (
            lambda i: (i.visible_mask.CopyFrom(i.amodal_mask), setattr(i, "occlusion_ratio", float("nan"))),
            BAD_OCCLUSION,
        ),
    ],
    ids=["nan-score", "score-1.5", "negative-score", "box-x", "nan-box", "inverted-box", "box-left", "occ", "nan-occ"],
)
def test_an_instance_out_of_range_is_refused_and_counted(kinematics, edit, reason) -> None:
    """A NaN score passed the min_score check (NaN < 0.25 is false) and a score of 5 made a target."""
    p = LocaliserPipeline(LocaliserConfig(), kinematics)
    s = sphere_scene()
    p.add_frame(frame_msg(s.depth_mm))
    feed_joints(p)
    msg = masks_msg([s.amodal, s.amodal])
    for inst in msg.instances:
        inst.box.x_min, inst.box.y_min, inst.box.x_max, inst.box.y_max = 280.0, 190.0, 400.0, 280.0
    edit(msg.instances[1])
    [out] = p.submit(msg, now=0.0)
    assert [t.instance_id for t in out.message.targets] == [0]
    assert out.rejects == {reason: 1}


def test_the_bounds_are_validated_with_their_field_name() -> None:
    from harvest_core.errors import ConfigError

    for override, name in [
        ({"max_instances": 0}, "max_instances"),
        ({"message_budget_s": 0.0}, "message_budget_s"),
        ({"max_frame_rate_hz": 0.5}, "max_frame_rate_hz"),
        ({"expected_width": 640}, "expected_width"),
        ({"other_size_cache_size": 0}, "other_size_cache_size"),
        ({"max_pending": 0}, "max_pending"),
        ({"masks_queue_size": 0}, "masks_queue_size"),
    ]:
        with pytest.raises(ConfigError) as exc:
            LocaliserConfig(**override)
        assert name in str(exc.value)


def test_a_small_frame_is_parsed_by_protobuf_and_a_real_one_as_a_view() -> None:
    """The flood's tiny frames cost ~1 us to parse this way instead of ~6 us through the view's field walker."""
    from harvest_core.errors import DecodeError
    from harvest_core.frames import RgbdFrameView
    from harvest_localiser.service import SMALL_FRAME_BYTES, parse_frame

    small = tiny_frame(3, STAMP).SerializeToString()
    assert len(small) <= SMALL_FRAME_BYTES and parse_frame(small).header.seq == 3
    big = frame_msg(sphere_scene().depth_mm).SerializeToString()
    view = parse_frame(big)
    assert isinstance(view, RgbdFrameView) and (view.width, view.height) == (640, 480)
    for bad in (small[:-3], b"\xff" * 16, big[: len(big) // 2]):
        with pytest.raises(DecodeError):
            parse_frame(bad)


def test_an_empty_camera_id_is_the_subscribed_cameras(kinematics) -> None:
    p = LocaliserPipeline(LocaliserConfig(), kinematics)
    s = sphere_scene()
    f = frame_msg(s.depth_mm)
    f.camera_id = ""
    p.add_frame(f)
    feed_joints(p)
    msg = masks_msg([s.amodal])
    msg.camera_id = ""
    [out] = p.submit(msg, now=0.0)
    assert len(out.message.targets) == 1
    [out] = p.submit(masks_msg([s.amodal]), now=0.0)  # "wrist" by name: the same frame
    assert len(out.message.targets) == 1
