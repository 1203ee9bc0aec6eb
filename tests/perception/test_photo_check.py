"""The real-photo check: label loaders (sidecar, YOLO, COCO), matching, AP, tiling and the CLI end to end."""

from __future__ import annotations

import json
from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from harvest_perception.photo_check import (
    PhotoCheckConfig,
    average_precision,
    detect_tiled,
    detect_views,
    load_labelled_photos,
    match_boxes,
    pr_curve,
    recall_by_width,
    tile_origins,
)


def _photo(path, w=200, h=150):
    img = np.full((h, w, 3), 60, np.uint8)
    cv2.circle(img, (50, 50), 20, (0, 140, 255), -1)
    cv2.imwrite(str(path), img)


def test_sidecar_yolo_and_coco_labels_agree(tmp_path):
    box = [30.0, 30.0, 70.0, 70.0]
    side = tmp_path / "side"
    side.mkdir()
    _photo(side / "a.jpg")
    (side / "a.json").write_text(json.dumps({"width": 200, "height": 150, "boxes": [box]}))
    yolo = tmp_path / "yolo"
    (yolo / "images").mkdir(parents=True)
    (yolo / "labels").mkdir()
    _photo(yolo / "images" / "a.jpg")
    # one box line and one polygon line (Roboflow / CVAT YOLO-seg export)
    (yolo / "labels" / "a.txt").write_text(
        "0 0.25 0.3333333 0.2 0.2666667\n0 0.15 0.2 0.35 0.2 0.35 0.4666667 0.15 0.4666667\n"
    )
    coco = tmp_path / "coco"
    coco.mkdir()
    _photo(coco / "a.jpg")
    (coco / "ann.json").write_text(
        json.dumps(
            {
                "images": [{"id": 1, "file_name": "a.jpg", "width": 200, "height": 150}],
                "annotations": [
                    {"id": 1, "image_id": 1, "bbox": [30, 30, 40, 40]},
                    {"id": 2, "image_id": 1, "segmentation": [[30, 30, 70, 30, 70, 70, 30, 70]]},
                ],
            }
        )
    )
    (s,) = load_labelled_photos(side)
    (y,) = load_labelled_photos(yolo)
    (c,) = load_labelled_photos(coco / "ann.json")
    assert np.allclose(s.boxes, [box], atol=1e-3)
    assert np.allclose(y.boxes, [box, box], atol=1e-3)
    assert np.allclose(c.boxes, [box, box], atol=1e-3)
    (bad := tmp_path / "bad" / "images").mkdir(parents=True)
    (tmp_path / "bad" / "labels").mkdir()
    _photo(bad / "a.jpg")
    (tmp_path / "bad" / "labels" / "a.txt").write_text("0 0.1 0.2 0.3\n")
    with pytest.raises(ValueError, match=r"a.txt:1"):
        load_labelled_photos(tmp_path / "bad")
    with pytest.raises(ValueError, match="no labelled photos"):
        load_labelled_photos(tmp_path / "bad" / "labels")


def test_matching_is_one_to_one_best_score_first():
    gt = np.array([[0, 0, 10, 10], [20, 0, 30, 10]], float)
    pred = np.array([[0, 0, 10, 10], [0, 0, 10, 11], [20, 0, 30, 10], [50, 50, 60, 60]], float)
    scores = np.array([0.9, 0.95, 0.5, 0.8])
    hits = match_boxes(pred, scores, gt, 0.5)
    assert hits.tolist() == [False, True, True, False]  # the duplicate with the lower score is a false positive
    _, recall, precision = pr_curve(scores, hits, len(gt))
    assert recall.tolist() == [0.5, 0.5, 0.5, 1.0]
    assert precision[-1] == pytest.approx(0.5)
    assert average_precision(np.array([0.5, 1.0]), np.array([1.0, 1.0])) == pytest.approx(1.0)
    assert average_precision(np.array([0.5]), np.array([1.0])) == pytest.approx(51 / 101)


def test_each_missed_label_gets_the_reason_of_its_nearest_detection():
    from harvest_perception.photo_check import MISS_REASONS, labels_matched, miss_reasons

    gt = np.array(
        [
            [0, 0, 100, 100],  # found
            [200, 0, 300, 100],  # only a low-scored detection fits it
            [400, 0, 500, 100],  # a detection covers its left third: a piece of the fruit
            [600, 0, 640, 40],  # inside a detection four times its area: several fruits in one box
            [0, 200, 100, 300],  # a detection shifted by 60 % of its width
            [400, 400, 450, 450],  # nothing near
            [200, 200, 300, 300],  # only a low-scored piece of it
        ],
        float,
    )
    pred = np.array(
        [
            [2, 2, 100, 100],
            [200, 0, 300, 100],
            [400, 0, 433, 100],
            [590, 0, 680, 80],
            [60, 200, 160, 300],
            [200, 400, 250, 450],
            [200, 200, 230, 300],
        ],
        float,
    )
    scores = np.array([0.9, 0.1, 0.8, 0.7, 0.6, 0.9, 0.05])
    matched = labels_matched(pred, scores, gt, 0.25, 0.5)
    assert matched.tolist() == [True, False, False, False, False, False, False]
    assert int(np.count_nonzero(match_boxes(pred, scores, gt, 0.5) & (scores >= 0.25))) == matched.sum()
    reasons = miss_reasons(pred, scores, gt, matched, 0.25, 0.5)
    assert reasons == ["low_confidence", "part", "larger", "offset", "none", "weak"]
    assert set(reasons) <= set(MISS_REASONS)


def test_tiles_cover_the_photo_and_merge_across_overlaps():
    assert tile_origins(100, 640, 0.25) == [0]
    o = tile_origins(1500, 640, 0.25)
    assert o[0] == 0 and o[-1] == 1500 - 640 and all(b - a <= 480 for a, b in zip(o, o[1:], strict=False))

    fruit = np.array([600.0, 300.0, 660.0, 360.0])  # straddles the first vertical tile edge at x = 640

    class FakeSegmenter:
        """Reports the fruit in each tile that contains any of it, clipped to the tile."""

        def segment(self, tile_rgb):
            x0 = int(tile_rgb[0, 0, 0]) * 10  # the tile origin, encoded in the image below
            b = fruit - [x0, 0, x0, 0]
            b = np.clip(b, 0, [640, 480, 640, 480])
            if b[2] - b[0] <= 0:
                return []
            return [SimpleNamespace(box=tuple(b), score=0.9)]

    w = 1300
    rgb = np.zeros((480, w, 3), np.uint8)
    for x0 in tile_origins(w, 640, 0.25):
        rgb[0, x0, 0] = x0 // 10
    boxes, scores = detect_tiled(FakeSegmenter(), rgb, PhotoCheckConfig(fruit_px=60))
    # The whole fruit from the second tile wins; the cut copy from the first is suppressed or scored lower.
    best = boxes[np.argmax(scores)]
    assert np.allclose(best, fruit)
    assert np.count_nonzero(scores >= 0.9) == 1


def test_weighted_box_fusion_keeps_what_every_view_finds_and_discounts_the_rest():
    from harvest_perception.postprocess import weighted_box_fusion

    a_b, a_s = np.array([[0.0, 0, 10, 10], [0.5, 0, 10.5, 10]]), np.array([0.9, 0.4])  # two boxes of one view
    b_b, b_s = np.array([[1.0, 0, 11, 10], [50, 50, 60, 60]]), np.array([0.7, 0.6])
    boxes, scores = weighted_box_fusion([a_b, b_b], [a_s, b_s], 0.55)
    order = np.argsort(-scores)
    boxes, scores = boxes[order], scores[order]
    # the fruit both views found: score-weighted box, mean score over the views
    assert scores[0] == pytest.approx((0.9 + 0.7) / 2)
    assert boxes[0] == pytest.approx([0.7 / 1.6, 0, 10 + 0.7 / 1.6, 10])
    # one view's second box of the same fruit is never fused with its own view's first; a box one view saw is halved
    assert sorted(scores[1:].round(3)) == [0.2, 0.3]
    assert len(scores) == 3
    zero_b, zero_s = weighted_box_fusion([np.array([[0.0, 0, 10, 10]])], [np.array([0.0])])
    assert np.allclose(zero_b, [[0, 0, 10, 10]]) and np.allclose(zero_s, [0.0])
    empty_b, empty_s = weighted_box_fusion([np.zeros((0, 4)), np.zeros((0, 4))], [np.zeros(0), np.zeros(0)])
    assert empty_b.shape == (0, 4) and empty_s.shape == (0,)


def test_test_time_views_map_back_to_the_photo_and_agree():
    """Scaled and mirrored views of a photo give boxes in the photo's pixels; a fruit every view finds keeps its
    score, and a spurious box that only the mirrored views report is discounted."""
    photo = np.zeros((300, 400, 3), np.uint8)
    photo[100:140, 60:110] = 255  # the fruit, off-centre so that a wrong un-mirroring would show

    class BlobSegmenter:
        def segment(self, tile_rgb):
            ys, xs = np.nonzero(tile_rgb[..., 0] > 127)
            out = [SimpleNamespace(box=(xs.min(), ys.min(), xs.max() + 1, ys.max() + 1), score=0.8)]
            if tile_rgb[0, 0, 1] == 1:  # the mirrored view: see a ghost in the top-left corner
                out.append(SimpleNamespace(box=(0, 0, 10, 10), score=0.6))
            return out

    photo[0, -1, 1] = 1  # lands at the mirrored view's origin
    cfg = PhotoCheckConfig(fruit_px=60, tta_scales=(0.8, 1.0, 1.25), tta_flip=True)
    boxes, scores = detect_views(BlobSegmenter(), photo, 1.5, cfg)
    best = boxes[np.argmax(scores)]
    assert best == pytest.approx([60, 100, 110, 140], abs=1.5)
    assert scores.max() == pytest.approx(0.8)
    ghost = np.argmin(np.abs(boxes[:, 0] - (400 - 10 / 1.5)))
    assert boxes[ghost] == pytest.approx([400 - 10 / 1.5, 0, 400, 10 / 1.5], abs=1.5)  # at the photo's top right
    assert scores[ghost] < 0.6 / 1.9  # 3 of 6 views (or fewer, where rescaling blurred the marker away)
    single, single_s = detect_views(BlobSegmenter(), photo, 1.5, PhotoCheckConfig(fruit_px=60))
    assert len(single_s) == 1 and single[0] == pytest.approx([60, 100, 110, 140], abs=1.0)


def test_config_errors_name_the_field():
    from harvest_core.errors import ConfigError

    with pytest.raises(ConfigError, match="'fruit_px'"):
        PhotoCheckConfig(fruit_px=0)
    with pytest.raises(ConfigError, match="'overlap'"):
        PhotoCheckConfig(overlap=0.95)
    with pytest.raises(ConfigError, match="'min_precision'"):
        PhotoCheckConfig(min_precision=0)
    with pytest.raises(ConfigError, match="'tta_scales'"):
        PhotoCheckConfig(tta_scales=())
    with pytest.raises(ConfigError, match="'tta_scales'"):
        PhotoCheckConfig(tta_scales=(1.0, 10.0))


@pytest.mark.slow  # the CLI in a subprocess with the model (about 4 s)
def test_cli_runs_the_committed_model(tmp_path):
    """End to end on a sim frame of the training distribution: the fruit is found and the files are written."""
    from harvest_core.cli import main

    d = tmp_path / "photos"
    d.mkdir()
    img = np.full((480, 640, 3), (40, 90, 40), np.uint8)
    for x, y in ((200, 200), (420, 260)):
        cv2.circle(img, (x, y), 32, (20, 130, 245), -1)
    cv2.imwrite(str(d / "p.png"), img)
    (d / "p.json").write_text(json.dumps({"boxes": [[168, 168, 232, 232], [388, 228, 452, 292]]}))
    out = tmp_path / "out"
    rc = main(["photo-check", str(d), "--fruit-px", "64", "--no-progress", "-o", str(out)])
    assert rc == 0
    res = json.loads((out / "photo_check.json").read_text())[0]
    assert res["labels"] == 2 and res["per_photo"][0]["scale"] == pytest.approx(1.0)
    assert 0.0 <= res["recall"] <= 1.0 and (out / "photo_check_pr.png").stat().st_size > 1000
    found = round(res["recall"] * res["labels"])
    assert sum(res["misses"].values()) == res["labels"] - found  # every missed label has its reason
    assert "| model | missed |" in (out / "photo_check.md").read_text()
    # both 64 px fruits sit in the bin at the training width (1.0-1.3x); found counts agree with the recalls
    [b] = [b for b in res["by_width"] if b["labels"]]
    assert b["width_px"] == [64.0, 83.2] and b["labels"] == 2 and b["found"] == found
    best = res["best_recall_at_min_precision"]
    assert b["found_at_best"] == (0 if best is None else round(best * res["labels"]))
    assert "| model | 0-38 px |" in (out / "photo_check.md").read_text()
    assert main(["photo-check", str(d), "--no-progress", "--train-coco", str(tmp_path / "none.json")]) == 2
    # --tta: six views, the setting recorded with the result and in the report
    assert main(["photo-check", str(d), "--fruit-px", "64", "--no-progress", "--tta", "--sheets", "-o", str(out)]) == 0
    assert all((out / "gda-yolo11n" / f).stat().st_size > 1000 for f in ("false_positives.jpg", "missed.jpg"))
    tta = json.loads((out / "photo_check.json").read_text())[0]
    assert tta["config"]["tta_scales"] == [0.8, 1.0, 1.25] and tta["config"]["tta_flip"] is True
    assert "test-time augmentation: scales 0.8, 1, 1.25, mirrored" in (out / "photo_check.md").read_text()


def test_recall_by_width_bins_labels_by_their_size_at_the_training_fruit_width():
    widths = np.array([10.0, 29.9, 30.0, 49.9, 50.0, 64.9, 65.0, 84.9, 85.0, 400.0])
    found = np.array([0, 1, 0, 0, 1, 1, 1, 0, 1, 1], bool)
    at_best = found & (widths >= 50)
    rows = recall_by_width(widths, found, at_best, fruit_px=50.0)
    assert [r["width_px"] for r in rows] == [
        [0.0, 30.0],
        [30.0, 40.0],
        [40.0, 50.0],
        [50.0, 65.0],
        [65.0, 85.0],
        [85.0, None],
    ]
    assert [r["labels"] for r in rows] == [2, 1, 1, 2, 2, 2]
    assert [r["found"] for r in rows] == [1, 0, 0, 2, 1, 2]
    assert [r["found_at_best"] for r in rows] == [0, 0, 0, 2, 1, 2]
    assert sum(r["labels"] for r in rows) == len(widths)  # every label in one bin, the largest included


def test_sheets_show_the_false_positives_best_first_and_every_missed_label(tmp_path):
    from harvest_perception.photo_check import SHEET_COLS, SHEET_TILE_PX, LabelledPhoto, crop_tile, write_sheets

    photos = []
    for i in range(2):
        _photo(tmp_path / f"p{i}.png")
        photos.append(LabelledPhoto(tmp_path / f"p{i}.png", np.array([[30.0, 30, 70, 70], [120, 60, 160, 100]])))
    # photo 0: label 0 hit (0.9), a false positive at 0.6 and one below conf; photo 1: a false positive at 0.8
    per_photo = [
        (np.array([[30.0, 30, 70, 70], [100, 100, 130, 130], [0, 0, 20, 20]]), np.array([0.9, 0.6, 0.1]),
         np.array([True, False, False]), photos[0].boxes),
        (np.array([[150.0, 10, 190, 50]]), np.array([0.8]), np.array([False]), photos[1].boxes),
    ]  # fmt: skip
    fp_path, miss_path = write_sheets(photos, per_photo, 0.3, 0.5, tmp_path / "sheets")
    fp, miss = cv2.imread(str(fp_path)), cv2.imread(str(miss_path))
    t = SHEET_TILE_PX
    assert fp.shape == (24 + t + 2, SHEET_COLS * (t + 2), 3) and miss.shape == fp.shape
    # two false positives at conf 0.3, photo 1's 0.8 first: its tile is photo 1's crop, not photo 0's
    bgr1 = cv2.imread(str(photos[1].path))
    want = crop_tile(bgr1, per_photo[1][0][0], "#2 0.80", (0, 0, 255))
    assert np.abs(fp[24 : 24 + t, :t].astype(int) - want).mean() < 8  # JPEG
    assert fp[24 : 24 + t, 2 * (t + 2) + 4 :].min() > 235  # a third tile would be the 0.1 one: none
    # three misses (photo 0's second label, both of photo 1's), the one hit is not among them
    assert miss[24 : 24 + t, : 3 * (t + 2) - 2].std() > 5 and miss[24 : 24 + t, 3 * (t + 2) + 4 :].min() > 235
    # a box at the photo's corner: the crop is padded grey, never out of bounds
    tile = crop_tile(bgr1, np.array([-10.0, -10, 10, 10]), "edge", (0, 0, 255))
    assert tile.shape == (t, t, 3) and (tile[2, 2] == 114).all()
