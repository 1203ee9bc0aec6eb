"""lab/scripts/eval-by-peel-colour.py: each fruit goes to the colour group of its visible pixels' hue, and a group's
AP@50 ignores the other groups' fruits (crowd), so a detection of one of them is neither a hit nor a miss."""

from __future__ import annotations

import contextlib
import io
import json

import cv2
import numpy as np
import pytest

pytest.importorskip("pycocotools")
from pycocotools import mask as mask_utils  # noqa: E402
from pycocotools.coco import COCO  # noqa: E402

from tests.helpers import load_script  # noqa: E402


@pytest.fixture(scope="module")
def script():
    return load_script("eval-by-peel-colour.py")


def _rle(mask: np.ndarray) -> dict:
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    rle["counts"] = rle["counts"].decode()
    return rle


@pytest.fixture
def two_fruits(tmp_path):
    """One frame, an orange fruit (hue 15) on the left and a green one (hue 50) on the right."""
    h, w = 64, 96
    hsv = np.zeros((h, w, 3), np.uint8)
    hsv[..., 1:] = 200
    masks = []
    for cx, hue in ((24, 15), (72, 50)):
        m = np.zeros((h, w), np.uint8)
        cv2.circle(m, (cx, 32), 14, 1, -1)
        hsv[m.astype(bool), 0] = hue
        masks.append(m.astype(bool))
    (tmp_path / "images").mkdir()
    cv2.imwrite(str(tmp_path / "images/f.png"), cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR))
    anns = [
        {
            "id": i + 1,
            "image_id": 1,
            "category_id": 1,
            "segmentation": _rle(m),
            "visible_segmentation": _rle(m),
            "area": float(m.sum()),
            "bbox": list(map(float, cv2.boundingRect(m.astype(np.uint8)))),
            "iscrowd": 0,
        }
        for i, m in enumerate(masks)
    ]
    data = {
        "images": [{"id": 1, "file_name": "images/f.png", "width": w, "height": h}],
        "annotations": anns,
        "categories": [{"id": 1, "name": "citrus"}],
    }
    (tmp_path / "annotations_test.json").write_text(json.dumps(data))
    with contextlib.redirect_stdout(io.StringIO()):
        coco = COCO(str(tmp_path / "annotations_test.json"))
    return coco, tmp_path, masks


def test_fruits_are_grouped_by_the_hue_they_show(script, two_fruits):
    coco, root, _ = two_fruits
    groups = script.colour_groups(script.fruit_hues(coco, root), (25.0, 35.0))
    assert groups == {"orange": {1}, "yellow": set(), "green": {2}}


def test_a_group_ignores_the_other_groups_fruits(script, two_fruits):
    coco, root, masks = two_fruits
    found_orange = [{"image_id": 1, "category_id": 1, "segmentation": _rle(masks[0]), "score": 0.9}]
    assert script.ap50(coco, found_orange, {1}) == pytest.approx(1.0)  # the green fruit is not a miss here
    assert script.ap50(coco, found_orange, {2}) == pytest.approx(0.0)  # nor the orange detection a hit here
    assert 0.4 < script.ap50(coco, found_orange, None) < 0.6  # together: one of two found
    # a detection of the ignored fruit is no false positive: the orange group still scores 1
    both = found_orange + [{"image_id": 1, "category_id": 1, "segmentation": _rle(masks[1]), "score": 0.95}]
    assert script.ap50(coco, both, {1}) == pytest.approx(1.0)
