"""Post-processing: confidence filter, NMS, end-to-end rows, and masks equal to Ultralytics' process_mask_native."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_perception.postprocess import (
    MaskDecoder,
    decode_detections,
    decode_end2end,
    nms,
    upsample_operator,
)
from harvest_perception.preprocess import letterbox_geometry


def _output0(rows: list[tuple], nc: int, nm: int = 2, anchors: int = 50) -> np.ndarray:
    """output0 [4 + nc + nm, anchors] with ``rows`` = (cx, cy, w, h, scores..., coeffs...) in the first anchors."""
    det = np.zeros((4 + nc + nm, anchors), np.float32)
    for i, row in enumerate(rows):
        det[: len(row), i] = row
    return det


def _reference_nms(boxes, scores, thr):
    order = list(np.argsort(-scores, kind="stable"))
    keep = []
    while order:
        i = order.pop(0)
        keep.append(i)
        rest = []
        for j in order:
            xx1, yy1 = max(boxes[i, 0], boxes[j, 0]), max(boxes[i, 1], boxes[j, 1])
            xx2, yy2 = min(boxes[i, 2], boxes[j, 2]), min(boxes[i, 3], boxes[j, 3])
            inter = max(xx2 - xx1, 0) * max(yy2 - yy1, 0)
            union = (
                (boxes[i, 2] - boxes[i, 0]) * (boxes[i, 3] - boxes[i, 1])
                + (boxes[j, 2] - boxes[j, 0]) * (boxes[j, 3] - boxes[j, 1])
                - inter
            )
            if not inter / union > thr:
                rest.append(j)
        order = rest
    return np.array(keep)


def test_nms_matches_greedy_reference():
    rng = np.random.default_rng(0)
    xy = rng.uniform(0, 200, (300, 2))
    boxes = np.concatenate([xy, xy + rng.uniform(5, 60, (300, 2))], 1).astype(np.float32)
    scores = rng.permutation(300).astype(np.float32) / 300 + 0.001  # distinct
    for thr in (0.3, 0.5, 0.7):
        np.testing.assert_array_equal(nms(boxes, scores, thr), _reference_nms(boxes, scores, thr))


def test_confidence_is_strictly_greater_and_best_class_wins():
    det = _output0(
        [
            (50, 50, 20, 20, 0.10, 0.80, 1, 0),  # class 1 at 0.8
            (150, 50, 20, 20, 0.25, 0.00, 1, 0),  # exactly conf: dropped (Ultralytics keeps > conf)
            (150, 150, 20, 20, 0.30, 0.20, 0, 1),  # class 0 at 0.3
        ],
        nc=2,
    )
    d = decode_detections(det, num_classes=2, conf=0.25, iou=0.7)
    assert len(d) == 2
    np.testing.assert_allclose(d.scores, [0.8, 0.3])
    np.testing.assert_array_equal(d.class_ids, [1, 0])
    np.testing.assert_allclose(d.boxes[0], [40, 40, 60, 60])
    np.testing.assert_allclose(d.coeffs, [[1, 0], [0, 1]])


def test_class_aware_and_agnostic_nms():
    same_place = [(50, 50, 20, 20, 0.9, 0.0), (51, 50, 20, 20, 0.0, 0.8), (50, 51, 20, 20, 0.7, 0.0)]
    det = _output0(same_place, nc=2, nm=0)
    aware = decode_detections(det, 2, conf=0.25, iou=0.7)
    assert aware.class_ids.tolist() == [0, 1]  # the class-1 box survives beside the class-0 one
    agnostic = decode_detections(det, 2, conf=0.25, iou=0.7, agnostic=True)
    assert agnostic.class_ids.tolist() == [0]
    only_1 = decode_detections(det, 2, conf=0.25, iou=0.7, classes=np.array([1]))
    assert only_1.class_ids.tolist() == [1]


def test_max_det_and_empty():
    rows = [(10 + 30 * i, 10, 10, 10, 0.3 + 0.01 * i) for i in range(20)]
    det = _output0(rows, nc=1, nm=0)
    d = decode_detections(det, 1, conf=0.25, iou=0.7, max_det=5)
    assert len(d) == 5 and d.scores[0] == pytest.approx(0.49)
    empty = decode_detections(np.zeros((4 + 1 + 32, 100), np.float32), 1, conf=0.25, iou=0.7)
    assert len(empty) == 0 and empty.coeffs.shape == (0, 32)


def test_end2end_rows():
    det = np.zeros((300, 6 + 2), np.float32)
    det[0] = (10, 10, 50, 60, 0.9, 2, 1, 1)
    det[1] = (0, 0, 5, 5, 0.2, 0, 0, 0)
    det[2] = (20, 20, 30, 30, 0.5, 1, 0, 1)
    d = decode_end2end(det, conf=0.25)
    assert d.class_ids.tolist() == [2, 1] and d.boxes[0].tolist() == [10, 10, 50, 60]
    assert decode_end2end(det, conf=0.25, classes=np.array([1])).class_ids.tolist() == [1]
    assert len(decode_end2end(det, conf=0.25, max_det=1)) == 1


@pytest.mark.parametrize(
    ("proto_len", "src_len", "f", "top", "content"), [(80, 480, 1, 0, 80), (80, 480, 4, 40, 240), (64, 123, 2, 10, 20)]
)
def test_upsample_operator_rows_are_convex_combinations(proto_len, src_len, f, top, content):
    op = upsample_operator(proto_len, src_len, f, top, content)
    assert op.shape == (src_len, proto_len)
    assert np.all(op >= 0)
    np.testing.assert_allclose(op.sum(axis=1), 1.0, atol=1e-12)
    assert np.count_nonzero(op, axis=1).max() <= 4


def test_mask_of_a_disc_prototype():
    """One prototype, positive inside a disc: the mask is that disc in the source frame, cut to the box."""
    mh = mw = 80
    yy, xx = np.mgrid[:mh, :mw]
    proto = (20.0 - np.hypot(xx - 40, yy - 50)).astype(np.float32)[None]  # disc r=20 at (40, 50) in proto pixels
    src_hw = (480, 640)
    g = letterbox_geometry(src_hw, (320, 320))  # gain 0.5, pad_top 40; proto pixel = 4 input px = 8 source px
    box_src = np.array([[0, 0, 640, 480]], np.float32)
    ((x0, y0, crop),) = MaskDecoder((mh, mw)).decode(proto, np.ones((1, 1), np.float32), box_src, src_hw)
    full = np.zeros(src_hw, bool)
    full[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]] = crop
    # the disc's centre in source pixels: proto (40, 50) -> input (160 + 2, 200 + 2) - pad -> / gain
    cx, cy = ((40 + 0.5) * 4 - g.pad_left) / 0.5, ((50 + 0.5) * 4 - g.pad_top) / 0.5
    sy, sx = np.mgrid[: src_hw[0], : src_hw[1]]
    disc = np.hypot(sx + 0.5 - cx, sy + 0.5 - cy) < 20 * 8
    iou = (full & disc).sum() / (full | disc).sum()
    assert iou > 0.97
    ((bx0, by0, bcrop),) = MaskDecoder((mh, mw)).decode(
        proto, np.ones((1, 1), np.float32), np.array([[300.5, 0, 400, 480]], np.float32), src_hw
    )
    assert bx0 == 301 and bcrop.shape == (480, 99)  # pixels with 300.5 <= col < 400


def test_empty_and_degenerate_boxes_give_none():
    proto = -np.ones((1, 16, 16), np.float32)
    dec = MaskDecoder((16, 16))
    out = dec.decode(
        proto, np.ones((2, 1), np.float32), np.array([[0, 0, 50, 50], [10, 10, 10.0, 40]], np.float32), (64, 64)
    )
    assert out == [None, None]


FRAME_SHAPES = [(480, 640), (640, 480), (300, 301), (123, 457), (720, 1280), (320, 320)]


@pytest.mark.parametrize("input_hw", [(320, 320), (256, 416), (640, 640)])
@pytest.mark.parametrize("src_hw", FRAME_SHAPES)
def test_masks_equal_ultralytics_process_mask_native(ultralytics_offline, src_hw, input_hw):
    import torch
    from ultralytics.utils.ops import process_mask_native

    rng = np.random.default_rng(hash((src_hw, input_hw)) % 2**32)
    nm, mh, mw = 32, input_hw[0] // 4, input_hw[1] // 4
    # Smooth prototypes (as a network's are) so the masks have real regions and boundaries.
    coarse = rng.standard_normal((nm, mh // 8 + 2, mw // 8 + 2)).astype(np.float32)
    protos = torch.nn.functional.interpolate(torch.from_numpy(coarse)[None], (mh, mw), mode="bicubic")[0].numpy()
    coeffs = rng.standard_normal((12, nm)).astype(np.float32)
    h, w = src_hw
    xy = rng.uniform(-20, [w, h], (12, 2))
    boxes = np.clip(np.concatenate([xy, xy + rng.uniform(4, [w / 2, h / 2], (12, 2))], 1), 0, [w, h, w, h]).astype(
        np.float32
    )
    expected = (
        process_mask_native(torch.from_numpy(protos), torch.from_numpy(coeffs), torch.from_numpy(boxes), src_hw).numpy()
        > 0
    )
    got = MaskDecoder((mh, mw)).decode(protos, coeffs, boxes, src_hw)
    for k, item in enumerate(got):
        if item is None:
            assert not expected[k].any()
            continue
        x0, y0, crop = item
        full = np.zeros(src_hw, bool)
        full[y0 : y0 + crop.shape[0], x0 : x0 + crop.shape[1]] = crop
        union = (full | expected[k]).sum()
        disagree = (full ^ expected[k]).sum()
        assert disagree <= max(2, 1e-3 * union), (k, disagree, union)  # float rounding at logit == 0 only
