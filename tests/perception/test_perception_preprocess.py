"""Letterbox: the same input tensor as Ultralytics' LetterBox, and the inverse box mapping of scale_boxes."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_perception.errors import FrameError
from harvest_perception.preprocess import PAD_VALUE, Letterbox, letterbox_geometry

SHAPES = [(480, 640), (640, 480), (320, 320), (300, 301), (123, 457), (720, 1280), (1, 5), (641, 639)]
INPUTS = [(320, 320), (640, 640), (256, 416)]


def _rgb(h: int, w: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize("dst", INPUTS)
@pytest.mark.parametrize("src", SHAPES)
def test_tensor_equals_ultralytics_letterbox(ultralytics_offline, src, dst):
    from ultralytics.data.augment import LetterBox

    rgb = _rgb(*src)
    expected = LetterBox(dst, auto=False, stride=32)(image=rgb)  # channel order is irrelevant to LetterBox
    tensor, g = Letterbox(dst)(rgb)
    ours = tensor[0].transpose(1, 2, 0)
    np.testing.assert_array_equal(ours, expected.astype(np.float32) / np.float32(255))
    assert g.dst_hw == dst


@pytest.mark.parametrize("dst", INPUTS)
@pytest.mark.parametrize("src", SHAPES)
def test_boxes_back_to_source_equal_scale_boxes(ultralytics_offline, src, dst):
    import torch
    from ultralytics.utils.ops import scale_boxes

    rng = np.random.default_rng(1)
    corners = np.sort(rng.uniform(-10, max(dst) + 10, (20, 2, 2)), axis=1)  # [[x1, y1], [x2, y2]], x1<x2, y1<y2
    boxes = corners.reshape(20, 4).astype(np.float32)
    expected = scale_boxes(dst, torch.from_numpy(boxes.copy()), src).numpy()
    ours = letterbox_geometry(src, dst).boxes_to_source(boxes.copy())
    np.testing.assert_allclose(ours, expected, rtol=0, atol=1e-4)


def test_padding_and_content():
    lb = Letterbox((320, 320))
    rgb = np.full((240, 320, 3), 200, np.uint8)
    tensor, g = lb(rgb)
    assert (g.pad_top, g.pad_left, g.new_hw) == (40, 0, (240, 320))
    pad = np.float32(PAD_VALUE) / np.float32(255)
    assert np.all(tensor[0, :, :40] == pad) and np.all(tensor[0, :, 280:] == pad)
    assert np.all(tensor[0, :, 40:280] == np.float32(200) / np.float32(255))


def test_buffers_are_reused_and_repadded_when_the_frame_size_changes():
    lb = Letterbox((320, 320))
    t1, _ = lb(np.full((240, 320, 3), 255, np.uint8))  # landscape: content in rows 40..280
    t2, g2 = lb(np.full((320, 240, 3), 0, np.uint8))  # portrait: content in cols 40..280, rows 0..40 padding again
    assert t1 is t2 and g2.pad_left == 40
    pad = np.float32(PAD_VALUE) / np.float32(255)
    assert np.all(t2[0, :, :, :40] == pad) and np.all(t2[0, :, :, 280:] == pad)
    assert np.all(t2[0, :, :, 40:280] == 0)  # no stale pixels of the landscape frame


def test_channel_order_is_kept():
    rgb = np.zeros((64, 64, 3), np.uint8)
    rgb[..., 0] = 255  # red
    tensor, _ = Letterbox((64, 64))(rgb)
    assert tensor[0, 0].min() == 1.0 and tensor[0, 1].max() == 0.0 and tensor[0, 2].max() == 0.0


@pytest.mark.parametrize(
    "bad", [np.zeros((10, 10), np.uint8), np.zeros((10, 10, 4), np.uint8), np.zeros((8, 8, 3), np.float32)]
)
def test_non_rgb_input_is_a_frame_error(bad):
    with pytest.raises(FrameError, match="HxWx3 uint8"):
        Letterbox((64, 64))(bad)
