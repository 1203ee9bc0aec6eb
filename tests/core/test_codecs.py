from __future__ import annotations

import numpy as np
import pytest

from harvest.v1 import camera_pb2, perception_pb2
from harvest_core.errors import DecodeError
from harvest_core.frames import decode_depth, decode_rgb, encode_rgbd, intrinsics_msg, k_matrix
from harvest_core.masks import bounding_box, decode_crop, decode_mask, encode_mask


@pytest.fixture
def rgbd():
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, (48, 64, 3), dtype=np.uint8), rng.integers(0, 65535, (48, 64), dtype=np.uint16)


@pytest.mark.parametrize("rgb_codec", ["rgb8", "png"])
@pytest.mark.parametrize("depth_codec", ["u16", "png16"])
def test_lossless_frame_round_trip(rgbd, rgb_codec, depth_codec):
    rgb, depth = rgbd
    intr = intrinsics_msg(64, 48, 60.0, 60.0, 32.0, 24.0)
    f = encode_rgbd(rgb, depth, intr, 5, 1, "r", rgb_codec=rgb_codec, depth_codec=depth_codec)
    f = camera_pb2.RgbdFrame.FromString(f.SerializeToString())
    assert np.array_equal(decode_rgb(f), rgb)
    assert np.array_equal(decode_depth(f), depth)
    assert k_matrix(f.intrinsics)[0, 2] == 32.0


def test_jpeg_is_close(rgbd):
    rgb = np.full((48, 64, 3), 120, np.uint8)
    f = encode_rgbd(rgb, rgbd[1], intrinsics_msg(64, 48, 1, 1, 1, 1), 0, 0, "r", rgb_codec="jpeg")
    assert np.abs(decode_rgb(f).astype(int) - 120).max() <= 2


def test_wrong_sizes_raise_decode_error(rgbd):
    rgb, depth = rgbd
    f = encode_rgbd(rgb, depth, intrinsics_msg(64, 48, 1, 1, 1, 1), 0, 0, "r")
    f.width = 65
    with pytest.raises(DecodeError, match="65x48x3"):
        decode_rgb(f)
    with pytest.raises(DecodeError, match="uint16"):
        decode_depth(f)
    f.width, f.rgb_encoding = 64, camera_pb2.RGB_ENCODING_JPEG
    with pytest.raises(DecodeError, match="JPEG"):
        decode_rgb(f)


@pytest.mark.parametrize("codec", [perception_pb2.MASK_CODEC_BITPACK, perception_pb2.MASK_CODEC_RLE])
def test_mask_round_trip(codec):
    rng = np.random.default_rng(1)
    mask = np.zeros((60, 80), bool)
    mask[5:40, 10:70] = rng.random((35, 60)) > 0.3
    msg = encode_mask(mask, codec)
    assert (msg.x, msg.y) == bounding_box(mask)[:2]
    assert np.array_equal(decode_mask(msg, 60, 80), mask)
    # a crop beginning with a foreground pixel (RLE must start with an empty zero-run)
    full = np.ones((4, 4), bool)
    assert np.array_equal(decode_crop(encode_mask(full, codec)), full)


def test_empty_mask_and_compactness():
    assert decode_mask(encode_mask(np.zeros((10, 10), bool)), 10, 10).sum() == 0
    mask = np.zeros((480, 640), bool)
    mask[100:200, 100:200] = True
    assert len(encode_mask(mask).data) <= 100 * 100 // 8 + 1
    assert len(encode_mask(mask, perception_pb2.MASK_CODEC_RLE).data) < 100 * 4 * 3


def test_corrupt_mask_raises():
    msg = encode_mask(np.ones((8, 8), bool))
    msg.width = 9
    with pytest.raises(DecodeError):
        decode_crop(msg)
    msg = encode_mask(np.ones((8, 8), bool))
    with pytest.raises(DecodeError, match="exceeds"):
        decode_mask(msg, 4, 4)
