"""Dataset layout and label consistency: YOLO amodal polygons, COCO amodal/visible masks, occlusion subsets."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from pycocotools import mask as mask_utils

pytestmark = pytest.mark.slow  # writes a dataset with rendering (about 25 s)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    from harvest_sim.dataset import DatasetConfig, DatasetGenerator

    out = tmp_path_factory.mktemp("citrus")
    cfg = DatasetConfig(out_dir=out, seed=9, n_train=4, n_val=2, n_test=1, views_per_tree=4, subset_crops_per_class=2)
    info = DatasetGenerator(cfg, progress=False).run()
    return out, info


def test_layout_and_ready(dataset):
    root, info = dataset
    doc = yaml.safe_load((root / "data.yaml").read_text())
    assert doc["train"] == "images/train" and doc["val"] == "images/val" and doc["names"] == {0: "citrus"}
    assert len(list((root / "images" / "train").glob("*.jpg"))) == 4
    assert len(list((root / "labels" / "train").glob("*.txt"))) == 4
    ready = json.loads((root / "READY").read_text())
    assert ready["sha256"] == info["sha256"] and ready["counts"]["val"]["images"] == 2
    assert (root / "contact_sheet.png").exists()


def test_yolo_polygons_are_the_amodal_masks(dataset):
    root, _ = dataset
    coco = json.loads((root / "annotations_train.json").read_text())
    by_file = {}
    for img in coco["images"]:
        by_file[img["file_name"]] = [a for a in coco["annotations"] if a["image_id"] == img["id"]]
    checked = 0
    for file_name, anns in by_file.items():
        label = (root / file_name.replace("images/", "labels/", 1)).with_suffix(".txt")
        lines = [ln.split() for ln in label.read_text().splitlines()]
        assert len(lines) == len(anns)
        for parts, ann in zip(lines, anns, strict=True):
            assert parts[0] == "0" and len(parts) % 2 == 1 and len(parts) >= 7
            xy = np.array(parts[1:], float).reshape(-1, 2)
            assert xy.min() >= 0.0 and xy.max() <= 1.0
            poly = np.zeros((480, 640), np.uint8)
            cv2.fillPoly(poly, [np.round(xy * [640, 480] * 4 - 2).astype(np.int32)], 1, shift=2)
            amodal = mask_utils.decode(ann["segmentation"]).astype(bool)
            visible = mask_utils.decode(ann["visible_segmentation"]).astype(bool)
            iou = np.logical_and(poly, amodal).sum() / np.logical_or(poly, amodal).sum()
            assert iou > 0.9, f"{file_name}: polygon IoU {iou:.3f} with the amodal mask ({amodal.sum()} px)"
            assert not np.any(visible & ~amodal)
            assert ann["occlusion_ratio"] == pytest.approx(1 - visible.sum() / amodal.sum(), abs=1e-6)
            checked += 1
    assert checked > 0


def test_occlusion_subsets(dataset):
    root, info = dataset
    for level in ("zero", "low", "medium", "high"):
        sub = root / "occlusion" / level
        doc = yaml.safe_load((sub / "data.yaml").read_text())
        assert doc["val"] == "images"
        coco = json.loads((sub / "annotations.json").read_text())
        images = list((sub / "images").glob("*.jpg"))
        assert len(images) == info["subsets"][level] == len(coco["images"])
        # The 256 px crop sits unscaled in the centre of a 640 px grey canvas (the frame's long side), so the
        # model's 640 -> 320 input scale gives its fruits the training-frame size.
        img = cv2.imread(str(images[0]))
        assert img.shape == (640, 640, 3)
        assert np.all(np.abs(img[:150].astype(int) - 114) <= 3) and np.all(np.abs(img[-150:].astype(int) - 114) <= 3)
        for a in coco["annotations"]:
            x, y, w, h = a["bbox"]
            assert 192 - 1 <= x and x + w <= 448 + 1 and 192 - 1 <= y and y + h <= 448 + 1
        originals = [a for a in coco["annotations"] if not coco["images"][a["image_id"] - 1]["augmented"]]
        assert originals and all(a["occlusion_level"] == level for a in originals)


def _centre_fruit_ratios(root, split: str = "train") -> list[float]:
    """Per image, the occlusion ratio of the annotated fruit whose amodal box centre is nearest the image centre."""
    coco = json.loads((root / f"annotations_{split}.json").read_text())
    out = []
    for img in coco["images"]:
        anns = [a for a in coco["annotations"] if a["image_id"] == img["id"]]
        if not anns:
            continue
        c = np.array([img["width"] / 2, img["height"] / 2])
        nearest = min(anns, key=lambda a: np.hypot(*(np.array(a["bbox"][:2]) + np.array(a["bbox"][2:]) / 2 - c)))
        out.append(nearest["occlusion_ratio"])
    return out


def test_centre_level_weights_force_the_class_of_the_centre_fruit(tmp_path):
    """The close-range set (lab/scripts/train-close-range.sh) forces a class on each view's centre fruit; all-zero
    weights (the default) leave the views as dataset v2 renders them."""
    from harvest_sim.dataset import DatasetConfig, DatasetGenerator
    from harvest_sim.occlusion import OcclusionLevel
    from harvest_sim.views import ViewRandomisation

    rnd = ViewRandomisation(camera_distance_m=(0.2, 0.4))
    common = dict(seed=5, n_train=6, n_val=0, n_test=0, views_per_tree=3, subset_crops_per_class=0, randomisation=rnd)
    plain = DatasetConfig(out_dir=tmp_path / "plain", **common)
    high = DatasetConfig(out_dir=tmp_path / "high", centre_level_weights=(0.0, 0.0, 0.0, 1.0), **common)
    assert DatasetGenerator(plain)._centre_level(1, 0, 0) is None
    assert DatasetGenerator(high)._centre_level(1, 0, 0) is OcclusionLevel.HIGH
    for cfg in (plain, high):
        DatasetGenerator(cfg, progress=False).run()
    forced, natural = _centre_fruit_ratios(tmp_path / "high"), _centre_fruit_ratios(tmp_path / "plain")
    # the controller reaches the class for most centre fruits (not all: some cannot be covered from the pool)
    assert sum(r >= 0.5 for r in forced) >= 3 and np.mean(forced) > np.mean(natural) + 0.2


@pytest.mark.parametrize("weights", [(1.0, 1.0), (0.0, -1.0, 0.0, 1.0), (0.0, float("nan"), 0.0, 1.0)])
def test_bad_centre_level_weights_name_the_field(tmp_path, weights):
    from harvest_core.errors import ConfigError
    from harvest_sim.dataset import DatasetConfig

    with pytest.raises(ConfigError, match="centre_level_weights"):
        DatasetConfig(out_dir=tmp_path, centre_level_weights=weights)
