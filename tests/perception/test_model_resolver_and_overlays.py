"""One model resolver for every command (path, packaged file name or model id, '' = the packaged default), the
photo-check's training fruit width from the model's card on a fresh clone, and the overlays' legends."""

from __future__ import annotations

import json
import logging

import cv2
import numpy as np
import pytest

from harvest_core.cli import main
from harvest_core.errors import ConfigError
from harvest_perception.config import MODELS_DIR, PerceptionConfig, model_not_found, resolve_model_path
from harvest_perception.offline import draw_overlay
from harvest_perception.photo_check import (
    DEFAULT_TRAIN_FRUIT_PX,
    OVERLAY_COLOURS,
    card_fruit_px,
    choose_fruit_px,
    draw_check_overlay,
)


def test_a_model_id_resolves_to_the_packaged_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # no gda-yolo11n file here: the id must name the packaged one
    assert resolve_model_path("gda-yolo11n") == MODELS_DIR / "gda-yolo11n.onnx"
    assert resolve_model_path("yolo11n.int8") == MODELS_DIR / "yolo11n.int8.onnx"
    assert resolve_model_path("gda-yolo11n.onnx") == MODELS_DIR / "gda-yolo11n.onnx"
    assert resolve_model_path("") == MODELS_DIR / "gda-yolo11n.onnx"
    # a file of the working directory wins over the packaged one of the same name
    (tmp_path / "yolo11n.onnx").write_bytes(b"x")
    assert resolve_model_path("yolo11n.onnx").resolve() == tmp_path / "yolo11n.onnx"
    assert PerceptionConfig(model="gda-yolo11n").model_path == MODELS_DIR / "gda-yolo11n.onnx"
    with pytest.raises(
        ConfigError, match=r"no such ONNX file or packaged model id: nope \(packaged models: .*gda-yolo11n"
    ):
        PerceptionConfig(model="nope")
    assert "gda-yolo11n" in model_not_found("sub/nope.onnx")


def test_segment_takes_a_model_id(tmp_path):
    img = np.full((96, 128, 3), 60, np.uint8)
    cv2.imwrite(str(tmp_path / "a.png"), img)
    out = tmp_path / "out"
    assert main(["segment", str(tmp_path / "a.png"), "--model", "gda-yolo11n", "-o", str(out), "--threads", "1"]) == 0
    assert (out / "masks.json").is_file()


def test_the_packaged_cards_give_the_training_fruit_width():
    for name in ("gda-yolo11n", "yolo11n", "gda-yolo11n.int8", "yolo11n.int8"):
        assert card_fruit_px(MODELS_DIR / f"{name}.onnx") == 50.0


def test_fruit_width_precedence(tmp_path):
    gda = MODELS_DIR / "gda-yolo11n.onnx"
    assert choose_fruit_px(64.0, None, [gda]) == (64.0, "--fruit-px")
    coco = tmp_path / "train.json"
    coco.write_text(json.dumps({"annotations": [{"bbox": [0, 0, w, 10]} for w in (30, 40, 50)]}))
    assert choose_fruit_px(None, coco, [gda])[0] == 40.0
    with pytest.raises(FileNotFoundError, match="--train-coco"):
        choose_fruit_px(None, tmp_path / "missing.json", [gda])
    px, source = choose_fruit_px(None, None, [gda])
    assert px == 50.0 and "gda-yolo11n.md" in source
    mine = tmp_path / "mine.onnx"  # a user's model with no card: the documented default
    mine.write_bytes(b"x")
    px, source = choose_fruit_px(None, None, [mine])
    assert px == DEFAULT_TRAIN_FRUIT_PX and "default" in source


def test_photo_check_runs_on_a_fresh_clone_with_no_dataset(tmp_path, monkeypatch, caplog):
    """The README's `harvest photo-check PHOTOS` from a clone without data/: the card gives the fruit width."""
    monkeypatch.chdir(tmp_path)
    d = tmp_path / "photos"
    d.mkdir()
    img = np.full((240, 320, 3), (40, 90, 40), np.uint8)
    cv2.circle(img, (100, 100), 25, (20, 130, 245), -1)
    cv2.imwrite(str(d / "p.png"), img)
    (d / "p.json").write_text(json.dumps({"boxes": [[75, 75, 125, 125]]}))
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO):
        rc = main(["photo-check", str(d), "--no-progress", "--overlays", "-o", str(out), "--model", "gda-yolo11n"])
    assert rc == 0
    assert "training fruit width 50.0 px, from the model card gda-yolo11n.md" in caplog.text
    assert "(the model card gda-yolo11n.md)" in (out / "photo_check.md").read_text()
    assert (out / "gda-yolo11n" / "p_check.jpg").is_file()
    assert main(["photo-check", str(d), "--no-progress", "-o", str(out), "--model", "nope"]) == 2


def _has_colour(img: np.ndarray, colour: tuple[int, int, int]) -> bool:
    return bool(np.all(img == np.array(colour, img.dtype), axis=-1).any())


def test_the_photo_check_overlay_has_a_legend_of_its_box_colours():
    photo = np.full((300, 400, 3), 90, np.uint8)
    img = draw_check_overlay(photo, np.zeros((0, 4)), np.zeros((0, 4)), np.zeros(0, bool), 0.25, 0.5)
    # no box drawn, yet every box colour shows: the legend's swatches
    for colour, _ in OVERLAY_COLOURS.values():
        assert _has_colour(img, colour), colour
    assert not np.array_equal(img, photo)


def test_the_segment_overlay_has_a_legend():
    rgb = np.full((200, 300, 3), 90, np.uint8)
    out = draw_overlay(rgb, [])
    assert out.shape == rgb.shape and not np.array_equal(out, rgb)
    assert (out[:40, :200] == 255).any()  # the legend's white text, top left


def test_export_logs_the_models_hash_and_names_the_datasets():
    """`harvest export` logged only the dataset's hash where a reader looks for the model's."""
    pytest.importorskip("torch", reason="the [train] extra")
    from harvest_core.digest import file_sha256
    from harvest_perception.train.export import export_summary

    model = MODELS_DIR / "yolo11n.onnx"
    line = export_summary(MODELS_DIR / "best.pt", model, 480, True, 32, "sha256:acaf")
    assert f"model sha256:{file_sha256(model)}" in line and "training dataset hash sha256:acaf" in line
    assert line.index("model sha256") < line.index("dataset hash")


def test_the_demo_takes_a_model_id():
    from harvest_bringup.trial_config import DemoConfig

    assert DemoConfig(model="yolo11n").model == str(MODELS_DIR / "yolo11n.onnx")
    with pytest.raises(ConfigError, match="packaged model id: nope"):
        DemoConfig(model="nope")


def test_the_legend_goes_to_the_corner_it_hides_least():
    photo = np.full((300, 900, 3), 90, np.uint8)
    top_left_fruit = np.array([[5.0, 5.0, 120.0, 80.0]])
    img = draw_check_overlay(photo, top_left_fruit, np.zeros((0, 4)), np.zeros(0, bool), 0.25, 0.5)
    assert _has_colour(img[:150, 450:], OVERLAY_COLOURS["hit"][0])  # the swatches moved right, off the fruit
    assert not _has_colour(img[:, :450], OVERLAY_COLOURS["hit"][0])


def test_a_rendered_card_line_reads_back(tmp_path):
    pytest.importorskip("torch", reason="the [train] extra")
    from harvest_perception.train.model_card import ModelCardInputs, _fruit_line

    results = tmp_path / "results.json"
    results.write_text("{}")
    inp = ModelCardInputs("m", MODELS_DIR / "yolo11n.onnx", None, results, "m", train_fruit_px=47.5)
    (tmp_path / "m.md").write_text("# Model card: m\n\n" + "\n".join(_fruit_line(inp)) + "\n")
    assert card_fruit_px(tmp_path / "m.onnx") == 47.5
    assert _fruit_line(ModelCardInputs("m", MODELS_DIR / "yolo11n.onnx", None, results, "m")) == []
