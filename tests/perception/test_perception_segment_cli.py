"""``harvest segment``: overlay PNGs and COCO JSON whose masks decode to the Segmenter's."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from harvest_core.cli import main as harvest_main
from harvest_perception.offline import coco_rle
from harvest_perception.segment import Segmenter
from tests.perception.seg_models import synthetic_scene


def _rle_decode(rle: dict) -> np.ndarray:
    h, w = rle["size"]
    values = np.arange(len(rle["counts"])) % 2 == 1
    return np.repeat(values, rle["counts"]).reshape(w, h).T


def test_coco_rle_is_column_major_and_starts_with_zeros():
    m = np.zeros((3, 4), bool)
    m[0, 0] = m[1, 0] = m[2, 3] = True
    rle = coco_rle(m)
    assert rle == {"size": [3, 4], "counts": [0, 2, 9, 1]}
    np.testing.assert_array_equal(_rle_decode(rle), m)
    assert coco_rle(np.zeros((2, 2), bool))["counts"] == [4]


@pytest.mark.slow  # the CLI in a subprocess (about 2 s)
def test_segment_a_folder(tmp_path, model_320, capsys):
    src = tmp_path / "images"
    src.mkdir()
    scenes = {f"scene{i}.png": synthetic_scene(480, 640, seed=20 + i) for i in range(2)}
    for name, rgb in scenes.items():
        cv2.imwrite(str(src / name), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    (src / "notes.txt").write_text("not an image")
    out = tmp_path / "out"
    # compared with onnxruntime's Segmenter below: that backend, not the one "auto" would measure as fastest
    rc = harvest_main(
        [
            "segment",
            str(src),
            "--model",
            str(model_320),
            "--out",
            str(out),
            "--threads",
            "1",
            "--backend",
            "onnxruntime",
        ]
    )
    assert rc == 0
    coco = json.loads((out / "masks.json").read_text())
    assert [c["name"] for c in coco["categories"]] == ["0"]
    assert len(coco["images"]) == 2 and "2 images" in capsys.readouterr().out
    seg = Segmenter(model_320)
    for image in coco["images"]:
        name = image["file_name"].rsplit("/", 1)[-1]
        rgb = scenes[name]
        expected = seg.segment(rgb)
        anns = [a for a in coco["annotations"] if a["image_id"] == image["id"]]
        assert len(anns) == len(expected) > 0
        for ann, inst in zip(anns, expected, strict=True):
            np.testing.assert_array_equal(_rle_decode(ann["segmentation"]), inst.full_mask(480, 640))
            assert ann["area"] == inst.area and ann["score"] == pytest.approx(inst.score, abs=1e-5)
            x0, y0, x1, y1 = inst.box
            assert ann["bbox"] == pytest.approx([x0, y0, x1 - x0, y1 - y0], abs=0.01)
        overlay = cv2.imread(str(out / name))
        assert overlay.shape == (480, 640, 3) and not np.array_equal(overlay[..., ::-1], rgb)


def test_no_images_is_an_error(tmp_path, model_320):
    assert harvest_main(["segment", str(tmp_path), "--model", str(model_320)]) == 2


def test_help_describes_the_outputs(capsys):
    with pytest.raises(SystemExit):
        harvest_main(["segment", "--help"])
    text = capsys.readouterr().out
    assert "masks.json" in text and "COCO" in text and "--model" in text


def test_segment_takes_the_service_config_and_names_a_bad_field(tmp_path, model_320, caplog):
    """`harvest segment` reads the perception service's own TOML (flags generated from PerceptionConfig)."""
    toml = tmp_path / "perception.toml"
    toml.write_text("[perception]\nconf = 1.5\n")
    assert harvest_main(["segment", str(tmp_path), "--model", str(model_320), "--config", str(toml)]) == 2
    assert "config field 'conf'" in caplog.text
    caplog.clear()
    assert harvest_main(["segment", str(tmp_path), "--model", str(model_320), "--max-det", "many"]) == 2
    assert "config field 'max_det'" in caplog.text
