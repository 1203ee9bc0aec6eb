"""Size before work: decoders refuse forged sizes before allocating (issue 15, item 3)."""

from __future__ import annotations

import tracemalloc

import cv2
import numpy as np
import pytest

from harvest.v1 import camera_pb2, perception_pb2
from harvest_core.errors import DecodeError
from harvest_core.frames import MAX_FRAME_PIXELS, decode_depth, decode_rgb, image_header_size
from harvest_core.masks import decode_crop, decode_mask, encode_mask


def _peak_mb(fn) -> float:
    tracemalloc.start()
    try:
        with pytest.raises(DecodeError):
            fn()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def test_forged_rle_mask_is_refused_without_allocating():
    """The attack: a 68-byte RLE message declaring 262144 x 262144 (it crashed the localiser)."""
    msg = perception_pb2.CompactMask(codec=perception_pb2.MASK_CODEC_RLE, width=262144, height=262144)
    msg.data = np.array([0, 262144 * 262144 % (1 << 32)] * 8, "<u4").tobytes()
    assert _peak_mb(lambda: decode_crop(msg)) < 1.0
    assert _peak_mb(lambda: decode_mask(msg, 262144, 262144)) < 1.0
    # 4 bytes declaring 32768 x 32768 (it allocated 1 GiB)
    small = perception_pb2.CompactMask(codec=perception_pb2.MASK_CODEC_RLE, width=32768, height=32768, data=b"\0\0\0\0")
    assert _peak_mb(lambda: decode_mask(small, 32768, 32768)) < 1.0
    # a crop outside a legitimate frame is refused before its runs are expanded
    assert _peak_mb(lambda: decode_mask(small, 480, 640)) < 1.0


def test_rle_with_more_runs_than_pixels_is_refused():
    msg = perception_pb2.CompactMask(codec=perception_pb2.MASK_CODEC_RLE, width=2, height=2)
    msg.data = np.array([1, 0, 1, 0, 1, 0, 1], "<u4").tobytes()
    with pytest.raises(DecodeError, match="runs"):
        decode_crop(msg)


def test_valid_masks_still_round_trip():
    m = np.zeros((48, 64), bool)
    m[10:20, 5:30] = True
    for codec in (perception_pb2.MASK_CODEC_BITPACK, perception_pb2.MASK_CODEC_RLE):
        assert np.array_equal(decode_mask(encode_mask(m, codec), 48, 64), m)


def _frame(img: np.ndarray, ext: str, declared_hw: tuple[int, int]) -> camera_pb2.RgbdFrame:
    ok, buf = cv2.imencode(ext, img)
    assert ok
    enc = camera_pb2.RGB_ENCODING_PNG if ext == ".png" else camera_pb2.RGB_ENCODING_JPEG
    return camera_pb2.RgbdFrame(height=declared_hw[0], width=declared_hw[1], rgb=buf.tobytes(), rgb_encoding=enc)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_image_header_size(ext):
    ok, buf = cv2.imencode(ext, np.zeros((37, 53, 3), np.uint8))
    assert image_header_size(buf.tobytes()) == (53, 37)


@pytest.mark.parametrize("ext", [".png", ".jpg"])
def test_image_bomb_is_refused_from_its_header(ext):
    """The attack: a small PNG whose frame says 640 x 480 but whose image is huge (1.7 GB, 6 s per frame)."""
    big = np.zeros((3000, 4000, 3), np.uint8)  # stands in for 16000 x 16000: same path, less test memory
    frame = _frame(big, ext, (480, 640))
    assert _peak_mb(lambda: decode_rgb(frame)) < 5.0
    with pytest.raises(DecodeError, match="header says 4000x3000"):
        decode_rgb(frame)
    ok = _frame(np.zeros((480, 640, 3), np.uint8), ext, (480, 640))
    assert decode_rgb(ok).shape == (480, 640, 3)


def test_declared_size_over_the_limit_is_refused():
    side = int(np.sqrt(MAX_FRAME_PIXELS)) + 1
    frame = camera_pb2.RgbdFrame(height=side, width=side, rgb=b"x", rgb_encoding=camera_pb2.RGB_ENCODING_RGB8)
    with pytest.raises(DecodeError, match="limit"):
        decode_rgb(frame)
    frame.depth_encoding = camera_pb2.DEPTH_ENCODING_PNG16_MM
    with pytest.raises(DecodeError, match="limit"):
        decode_depth(frame)
    not_image = camera_pb2.RgbdFrame(height=4, width=4, rgb=b"GIF89a....", rgb_encoding=camera_pb2.RGB_ENCODING_PNG)
    with pytest.raises(DecodeError, match="neither PNG nor JPEG"):
        decode_rgb(not_image)
