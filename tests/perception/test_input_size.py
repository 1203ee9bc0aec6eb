"""The input size: a dynamic-input model letterboxed to a size per frame, and the rule that picks it from the depth."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_core.errors import ConfigError
from harvest_perception.config import MODELS_DIR, PerceptionConfig
from harvest_perception.errors import ModelLayoutError
from harvest_perception.input_size import (
    InputSizer,
    choose_input_size,
    expected_fruit_width_px,
    working_depth_m,
)
from harvest_perception.segment import Segmenter, SegmentOptions

GDA = MODELS_DIR / "gda-yolo11n.onnx"
needs_packaged = pytest.mark.skipif(not GDA.is_file(), reason="no packaged model")


# ---- the rule, on plain arrays ---------------------------------------------------------------------------------
def test_working_depth_is_the_lower_quartile_ignoring_holes():
    depth = np.full((480, 640), 2000, np.uint16)  # the canopy behind, 2 m
    depth[:160, :] = 300  # a third of the frame: fruit and leaves 0.3 m away
    depth[300:480, :] = 0  # holes (no data) do not count: 0.3 m is now half of the valid pixels
    assert working_depth_m(depth) == pytest.approx(0.3)
    assert working_depth_m(depth, quantile=0.9) == pytest.approx(2.0)
    assert working_depth_m(depth, step=1) == working_depth_m(depth)  # every 4th pixel (the default) is enough
    with pytest.raises(ValueError, match="step"):
        working_depth_m(depth, step=0)
    assert working_depth_m(np.zeros((48, 64), np.uint16)) is None
    with pytest.raises(ValueError, match="HxW"):
        working_depth_m(np.zeros((4, 4, 3), np.uint16))


def test_expected_fruit_width_is_the_pinhole_width():
    assert expected_fruit_width_px(0.3, 450.0, 0.075) == pytest.approx(112.5)
    assert expected_fruit_width_px(None, 450.0, 0.075) is None
    assert expected_fruit_width_px(0.3, 0.0, 0.075) is None  # a frame without intrinsics


@pytest.mark.parametrize(
    ("fruit_px", "size"),
    [
        (131.0, 384),  # the pre-grasp view's median fruit: 80 * 640 / 131 = 391 -> 384
        (50.0, 480),  # dataset v2's median fruit: the full default size
        (400.0, 256),  # fruit filling the frame: clamped to the smallest size
        (None, 480),  # no depth: the default
    ],
)
def test_choose_input_size_keeps_the_fruit_within_the_trained_sizes(fruit_px, size):
    assert choose_input_size(fruit_px, (480, 640), 480, 256, 80.0) == size


def test_input_sizer_counts_the_sizes_it_chose():
    sizer = InputSizer(480, 256, 80.0, 0.075)
    near = np.full((480, 640), 260, np.uint16)  # 450 px * 0.075 m / 0.26 m = 130 px wide
    far = np.full((480, 640), 1200, np.uint16)
    assert sizer(near, 450.0) == 384 and sizer(near, 450.0) == 384 and sizer(far, 450.0) == 480
    assert sizer(np.zeros((480, 640), np.uint16), 450.0) == 480  # no depth at all: the default
    assert sizer.summary() == "384:2 480:2"


# ---- the segmenter ---------------------------------------------------------------------------------------------
@needs_packaged
def test_packaged_models_take_any_input_size():
    from harvest_perception.model import SegmentationModel

    for name in ("gda-yolo11n.onnx", "yolo11n.onnx"):
        info = SegmentationModel(MODELS_DIR / name, intra_op_threads=1).info
        assert info.dynamic_input and info.input_hw == (480, 480)
        assert info.input_hw_for(320) == (320, 320) and info.input_hw_for(0) == (480, 480)
        with pytest.raises(ModelLayoutError, match="multiple of 32"):
            info.input_hw_for(300)


def _box_iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - ix
    return ix / area


@needs_packaged
def test_a_frame_segmented_at_another_size_maps_back_to_the_source():
    from .seg_models import sim_images

    seg = Segmenter(GDA, SegmentOptions(conf=0.25), intra_op_threads=1)
    assert seg.input_hw == (480, 480)
    _, rgb = sim_images(1)[0]  # the home view of a simulated tree: fruit the trained model finds
    h, w = rgb.shape[:2]
    default = seg.run(rgb)
    assert default.instances
    same = seg.run(rgb, 480)
    assert [i.box for i in same.instances] == [i.box for i in default.instances]  # 480 is the default
    small = seg.run(rgb, 320)
    assert small.image_hw == (h, w) and small.instances
    for inst in small.instances:  # boxes and masks in source pixels, whatever the input size
        x1, y1, x2, y2 = inst.box
        assert 0 <= x1 <= x2 <= w and 0 <= y1 <= y2 <= h
        assert inst.mask_x + inst.mask.shape[1] <= w and inst.mask_y + inst.mask.shape[0] <= h
    # the same fruit, found at both sizes
    best = default.instances[0].box
    assert max(_box_iou(best, i.box) for i in small.instances) > 0.8
    # the default size itself can be changed
    assert Segmenter(seg.model, input_size=384).input_hw == (384, 384)


@pytest.mark.slow  # exports a fixed-size model (about 4 s)
def test_a_fixed_input_model_refuses_another_size(model_320):
    seg = Segmenter(model_320, intra_op_threads=1)
    assert not seg.info.dynamic_input
    assert Segmenter(seg.model, input_size=320).input_hw == (320, 320)  # its own size is fine
    with pytest.raises(ModelLayoutError, match="harvest export --dynamic"):
        Segmenter(seg.model, input_size=480)
    with pytest.raises(ModelLayoutError, match="fixed"):
        seg.run(np.zeros((480, 640, 3), np.uint8), 256)


# ---- the service's config --------------------------------------------------------------------------------------
def test_input_size_from_depth_is_for_one_frame_at_a_time():
    with pytest.raises(ConfigError) as err:
        PerceptionConfig(input_size_from_depth=True, pipelined=True)
    assert err.value.field == "input_size_from_depth"
    with pytest.raises(ConfigError) as err:
        PerceptionConfig(input_size=320, min_input_size=352)
    assert err.value.field == "min_input_size"


def test_the_service_refuses_a_size_its_model_cannot_take(model_320):
    from harvest_perception.service import build_input_sizer, build_segmenter

    with pytest.raises(ConfigError) as err:
        build_segmenter(PerceptionConfig(model=str(model_320), input_size=480, intra_op_threads=1))
    assert err.value.field == "input_size"
    with pytest.raises(ConfigError) as err:
        build_segmenter(PerceptionConfig(model=str(model_320), input_size_from_depth=True, intra_op_threads=1))
    assert err.value.field == "input_size_from_depth"
    cfg = PerceptionConfig(model=str(model_320), intra_op_threads=1)
    assert build_input_sizer(cfg, build_segmenter(cfg)) is None
    # min_input_size bounds only the per-frame rule: a small fixed model runs with the defaults
    assert build_segmenter(PerceptionConfig(model=str(model_320), min_input_size=352, intra_op_threads=1))


@needs_packaged
def test_the_service_builds_the_depth_rule_for_a_dynamic_model():
    from harvest_perception.service import build_input_sizer, build_segmenter

    cfg = PerceptionConfig(input_size_from_depth=True, input_size=448, min_input_size=288, intra_op_threads=1)
    seg = build_segmenter(cfg)
    sizer = build_input_sizer(cfg, seg)
    assert seg.input_hw == (448, 448) and sizer is not None
    assert (sizer.max_size, sizer.min_size) == (448, 288)
