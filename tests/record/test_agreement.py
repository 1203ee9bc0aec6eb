"""Mask agreement statistics used by `harvest reinfer`."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_record.agreement import Agreement, greedy_pairs, iou_matrix


def _disc(cx, cy, r, h=40, w=60):
    yy, xx = np.mgrid[:h, :w]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r


def test_iou_matrix_values():
    a = np.zeros((4, 4), bool)
    a[:2] = True  # 8 px
    b = np.zeros((4, 4), bool)
    b[1:3] = True  # 8 px, 4 shared
    m = iou_matrix([a, b], [b, np.zeros((4, 4), bool)])
    assert m[0, 0] == pytest.approx(4 / 12)
    assert m[1, 0] == 1.0 and m[0, 1] == 0.0


def test_greedy_pairs_are_one_to_one_best_first():
    iou = np.array([[0.9, 0.8], [0.85, 0.1]])
    assert greedy_pairs(iou) == [(0, 0, 0.9), (1, 1, pytest.approx(0.1))]
    assert greedy_pairs(np.zeros((2, 0))) == []


def test_identical_masks_agree_perfectly_and_a_miss_is_counted():
    ag = Agreement(0.5)
    masks = [_disc(15, 20, 8), _disc(40, 20, 6)]
    assert ag.add_frame(masks, [m.copy() for m in masks[::-1]]) == 1.0
    assert ag.add_frame([], []) == 1.0
    frame = ag.add_frame(masks, [masks[0]])  # second instance missed
    assert frame == pytest.approx(0.5)
    d = ag.to_dict()
    assert d["frames_compared"] == 3 and d["instances_recorded"] == 4 and d["instances_new"] == 3
    assert d["matched"] == 3 and d["precision"] == 1.0 and d["recall"] == 0.75
    assert d["iou_mean"] == 1.0
    assert d["frame_iou_mean"] == pytest.approx(2.5 / 3)


def test_shifted_masks_lower_iou_and_threshold_counts():
    ag = Agreement(0.7)
    a, b = _disc(20, 20, 8), _disc(24, 20, 8)
    ag.add_frame([a], [b])
    d = ag.to_dict()
    expected = (a & b).sum() / (a | b).sum()
    assert d["iou_mean"] == pytest.approx(expected)
    assert d["matched"] == (1 if expected >= 0.7 else 0)
