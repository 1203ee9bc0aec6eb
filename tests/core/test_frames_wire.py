"""RGB-D frames without protobuf copies (issue 19): ``rgbd_payload`` writes the bytes of the same RgbdFrame that
``encode_rgbd`` builds, ``RgbdFrameView.parse`` reads any RgbdFrame's bytes with its pixels left in the payload,
and a malformed payload is a DecodeError, never a crash, a slice past the end or a large allocation."""

from __future__ import annotations

import numpy as np
import pytest

from harvest.v1 import camera_pb2
from harvest_core.errors import DecodeError
from harvest_core.frames import (
    RgbdFrameView,
    decode_depth,
    decode_rgb,
    encode_rgbd,
    intrinsics_msg,
    rgbd_payload,
)
from harvest_core.keys import stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, encoding_for
from tests.helpers import wait_matching, wait_until

H, W = 48, 64
RNG = np.random.default_rng(3)
RGB = RNG.integers(0, 256, (H, W, 3), dtype=np.uint8)
DEPTH = RNG.integers(0, 5000, (H, W), dtype=np.uint16)
INTR = intrinsics_msg(W, H, 50.0, 51.0, 31.5, 23.5, [0.1, -0.01, 0.0, 0.0, 0.001])


@pytest.mark.parametrize("rgb_codec", ["rgb8", "jpeg", "png"])
@pytest.mark.parametrize("depth_codec", ["u16", "png16"])
def test_the_payload_is_the_frame_encode_rgbd_builds(rgb_codec, depth_codec):
    kw = dict(stamp_ns=123, seq=9, robot_id="panda0", camera_id="wrist", rgb_codec=rgb_codec, depth_codec=depth_codec)
    payload = rgbd_payload(RGB, DEPTH, INTR, **kw)
    assert camera_pb2.RgbdFrame.FromString(bytes(payload)) == encode_rgbd(RGB, DEPTH, INTR, **kw)
    view = RgbdFrameView.parse(bytes(payload))
    assert view.header.seq == 9 and view.camera_id == "wrist" and view.intrinsics == INTR
    assert np.array_equal(decode_depth(view), DEPTH)
    if rgb_codec != "jpeg":
        assert np.array_equal(decode_rgb(view), RGB)
    assert view.message() == encode_rgbd(RGB, DEPTH, INTR, **kw)


def test_a_view_reads_protobufs_own_serialization_and_copies_no_pixels():
    frame = encode_rgbd(RGB, DEPTH, INTR, 5, 1, "panda0")
    payload = frame.SerializeToString()  # canonical field order: the pixels sit between metadata fields
    view = RgbdFrameView.parse(payload)
    assert view.meta.rgb == b"" and view.meta.depth == b"", "the metadata holds no pixels"
    assert view.rgb.obj is payload and view.depth.obj is payload, "the pixels are views into the payload"
    assert np.array_equal(decode_rgb(view), RGB) and np.array_equal(decode_depth(view), DEPTH)
    assert view.nbytes == RGB.nbytes + DEPTH.nbytes and view.HasField("intrinsics")
    light = view.without_rgb()
    assert light.rgb == b"" and isinstance(light.depth, bytes) and np.array_equal(decode_depth(light), DEPTH)


def _field(number: int, wire: int, body: bytes) -> bytes:
    return bytes([number << 3 | wire]) + body


@pytest.mark.parametrize(
    ("payload", "why"),
    [
        (_field(6, 2, b"\xff\xff\xff\xff\x0f") + b"abc", "declares"),  # a 4 GB rgb field in 8 bytes
        (_field(6, 2, b"\x05") + b"ab", "declares"),
        (b"\x80\x80", "truncated varint"),
        (b"\x32" + b"\xff" * 11, "varint"),
        (_field(3, 3, b""), "wire type 3"),
        (b"\x00\x01", "field number 0"),
        (_field(3, 1, b"\x01\x02"), "runs past"),  # fixed64 with 2 bytes left
        (_field(1, 2, b"\x03\xff\xff\xff"), "metadata does not parse"),  # the header sub-message is garbage
    ],
)
def test_a_malformed_payload_is_a_decode_error_naming_why(payload, why):
    with pytest.raises(DecodeError, match=why):
        RgbdFrameView.parse(payload)


def test_mutated_payloads_never_raise_anything_but_decode_error():
    good = bytes(rgbd_payload(RGB[:8, :8].copy(), DEPTH[:8, :8].copy(), intrinsics_msg(8, 8, 5, 5, 4, 4), 1, 2, "r"))
    rng = np.random.default_rng(0)
    for _ in range(400):
        b = bytearray(good)
        for i in rng.integers(0, len(b), int(rng.integers(1, 6))):
            b[i] = int(rng.integers(0, 256))
        cut = bytes(b[: int(rng.integers(0, len(b) + 1))])
        try:
            view = RgbdFrameView.parse(cut)
        except DecodeError:
            continue
        for decoder in (decode_rgb, decode_depth):
            try:
                decoder(view)
            except DecodeError:
                pass


def test_a_forged_size_is_refused_before_any_allocation():
    payload = rgbd_payload(RGB, DEPTH, INTR, 1, 1, "r")
    frame = camera_pb2.RgbdFrame.FromString(bytes(payload))
    frame.width, frame.height = 100_000, 100_000
    view = RgbdFrameView.parse(frame.SerializeToString())
    with pytest.raises(DecodeError, match="over the"):
        decode_rgb(view)
    with pytest.raises(DecodeError, match="over the"):
        decode_depth(view)


def test_a_subscriber_with_the_view_decoder_counts_malformed_payloads(client_session):
    st = stream("rgbd")
    key = st.key("wire")
    got: list = []
    sub = TypedSubscriber(
        client_session, key, st.message, st.delivery, on_message=got.append, decoder=RgbdFrameView.parse
    )
    pub = TypedPublisher(client_session, key, st.message, st.delivery)
    try:
        wait_matching(client_session, key)
        client_session.put(key, _field(6, 2, b"\x7f"), encoding=encoding_for(camera_pb2.RgbdFrame))
        client_session.put(key, bytes(rgbd_payload(RGB, DEPTH, INTR, 1, 1, "r")), encoding="application/json")
        pub.put_bytes(rgbd_payload(RGB, DEPTH, INTR, 7, 3, "wire"))
        wait_until(lambda: got, 5.0, "the good frame")
        [item] = got
        assert isinstance(item.message, RgbdFrameView) and item.message.header.seq == 3
        assert np.array_equal(decode_rgb(item.message), RGB)
        wait_until(lambda: sub.counters.malformed == 2, 5.0, "both bad payloads counted")
    finally:
        sub.close()
        pub.close()
