"""Our pipeline equals Ultralytics' own ``YOLO(model.onnx).predict`` on the same ONNX file and images.

Reference mode: ``retina_masks=True`` (``process_mask_native``), the Ultralytics path whose masks are in the source
image, which is what we publish. Per instance: boxes and scores within 1e-3, same class, mask IoU >= 0.99.
Models: the trained files of ``harvest_perception/models/`` when present, and exported layouts (1 class / 32
coefficients / 320x320, and 3 classes / 64 coefficients / 256x416).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from harvest_perception.segment import Instance, Segmenter, SegmentOptions
from tests.perception.seg_models import DATASET_TEST_IMAGES, load_test_images, sim_images, trained_models

pytestmark = pytest.mark.slow


def _ultralytics_instances(yolo, rgb: np.ndarray, opts: SegmentOptions, imgsz: tuple[int, int]):
    r = yolo.predict(
        cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),  # Ultralytics takes BGR arrays, as cv2.imread gives
        conf=opts.conf,
        iou=opts.iou,
        max_det=opts.max_det,
        retina_masks=True,
        # A dynamic-input ONNX would otherwise get Ultralytics' minimal-padding letterbox; ours is square, as
        # Ultralytics does it for a fixed-size model (the frame in the model's imgsz x imgsz input)
        rect=False,
        imgsz=list(imgsz),  # read from the metadata for a fixed-size model only
        verbose=False,
    )[0]
    if r.masks is None:
        return np.zeros((0, 4)), np.zeros(0), np.zeros(0), np.zeros((0, *rgb.shape[:2]), bool)
    return r.boxes.xyxy.numpy(), r.boxes.conf.numpy(), r.boxes.cls.numpy().astype(int), r.masks.data.numpy() > 0


def _assert_same(ours: list[Instance], ref, hw: tuple[int, int], where: str) -> int:
    boxes, scores, classes, masks = ref
    assert len(ours) == len(boxes), f"{where}: {len(ours)} instances, Ultralytics {len(boxes)}"
    used: set[int] = set()
    for k, inst in enumerate(ours):
        # match by box and score among the unmatched (equal scores may be ordered differently; boxes clipped to
        # the frame can coincide)
        cost = np.maximum(np.abs(boxes - np.array(inst.box)).max(axis=1), np.abs(scores - inst.score))
        cost[list(used)] = np.inf
        j = int(np.argmin(cost))
        used.add(j)
        np.testing.assert_allclose(inst.box, boxes[j], atol=1e-3, err_msg=f"{where} #{k} box")
        assert abs(inst.score - scores[j]) <= 1e-3, f"{where} #{k} score {inst.score} vs {scores[j]}"
        assert inst.class_id == classes[j], f"{where} #{k} class"
        full = inst.full_mask(*hw)
        iou = (full & masks[j]).sum() / max((full | masks[j]).sum(), 1)
        assert iou >= 0.99, f"{where} #{k}: mask IoU {iou:.4f}"
    return len(ours)


def _check(model_path, images, opts: SegmentOptions, ultralytics_offline, input_size: int = 0) -> int:
    yolo = ultralytics_offline.YOLO(str(model_path), task="segment")
    seg = Segmenter(model_path, opts, intra_op_threads=1, input_size=input_size)
    total = 0
    for name, rgb in images:
        ref = _ultralytics_instances(yolo, rgb, opts, seg.input_hw)
        total += _assert_same(seg.segment(rgb), ref, rgb.shape[:2], name)
    return total


def test_default_layout_matches_ultralytics(model_320, ultralytics_offline):
    total = _check(model_320, load_test_images(4), SegmentOptions(), ultralytics_offline)
    assert total > 50  # the test must compare real instances, not two empty lists


def test_nm64_three_classes_rectangular_input_matches_ultralytics(model_rect_nm64, ultralytics_offline):
    opts = SegmentOptions(conf=0.3, iou=0.5, max_det=100)
    total = _check(model_rect_nm64, load_test_images(2), opts, ultralytics_offline)
    assert total > 50


@pytest.mark.parametrize("model_path", trained_models(), ids=lambda p: p.name)
def test_trained_model_matches_ultralytics(model_path, ultralytics_offline):
    # dataset test images when generated, else simulator renders (CI has no dataset): real fruit either way
    images = load_test_images(12, synthetic=False) if DATASET_TEST_IMAGES.is_dir() else sim_images(4)
    totals = [_check(model_path, images, SegmentOptions(conf=conf), ultralytics_offline) for conf in (0.25, 0.05)]
    assert totals[0] >= 5, f"the trained model found only {totals[0]} fruit: the comparison would be vacuous"


@pytest.mark.parametrize("input_size", [320, 384])
def test_a_dynamic_model_at_another_input_size_matches_ultralytics(input_size, ultralytics_offline):
    """The per-frame input size (input_size_from_depth): same instances as Ultralytics at that imgsz."""
    path = next((p for p in trained_models() if p.name == "gda-yolo11n.onnx"), None)
    if path is None:
        pytest.skip("no packaged GDA model")
    images = load_test_images(6, synthetic=False) if DATASET_TEST_IMAGES.is_dir() else sim_images(3)
    total = _check(path, images, SegmentOptions(conf=0.1), ultralytics_offline, input_size=input_size)
    assert total >= 3
