"""``harvest export --int8``: an INT8 QDQ file beside the float model, with its metadata, that both backends load
and whose head decoding stayed float (issue 19, item 2)."""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from harvest_core.errors import ConfigError
from tests.perception.seg_models import synthetic_scene

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def calibration_dir(tmp_path_factory) -> Path:
    import cv2

    folder = tmp_path_factory.mktemp("calib")
    for i, (h, w) in enumerate(((480, 640), (320, 320), (360, 480))):
        cv2.imwrite(str(folder / f"img_{i}.jpg"), cv2.cvtColor(synthetic_scene(h, w, seed=i), cv2.COLOR_RGB2BGR))
    (folder / "notes.txt").write_text("not an image")
    return folder


@pytest.fixture(scope="module")
def quantised(model_320, calibration_dir, tmp_path_factory) -> tuple[Path, Path]:
    """A copy of the 320 test model and the INT8 file `harvest export --int8` writes beside it."""
    from harvest_perception.train.cli import _load, register_export
    from harvest_perception.train.config import ExportConfig
    from harvest_perception.train.export import export_models

    f32 = tmp_path_factory.mktemp("int8") / "m.onnx"
    shutil.copyfile(model_320, f32)
    parser = argparse.ArgumentParser()
    register_export(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["export", str(f32), "--int8", "--calibration-images", "2", "--calibration-data", str(calibration_dir)]
    )
    written = export_models(_load(ExportConfig, "export", args, base={"weights": str(args.weights)}))
    assert written == [f32.with_name("m.int8.onnx")]
    return f32, written[0]


def test_int8_file_keeps_the_metadata_and_records_the_quantisation(quantised):
    from harvest_perception.train.export import read_onnx_metadata

    f32, int8 = quantised
    a, b = read_onnx_metadata(f32), read_onnx_metadata(int8)
    assert {"names", "imgsz", "task", "stride"} <= set(a)
    for key, value in a.items():  # everything the float file says, the INT8 file says alike
        assert b.get(key) == value, key
    assert b["precision"] == "int8" and "precision" not in a
    record = json.loads(b["quantization"])
    assert record["calibration_images"] == 2 and record["float_model"] == "m.onnx"
    assert int8.stat().st_size < 0.4 * f32.stat().st_size  # int8 weights: about a quarter


def test_the_head_decoding_stays_float_and_the_convolutions_are_quantised(quantised):
    import onnx

    graph = onnx.load(str(quantised[1])).graph
    producer = {o: n for n in graph.node for o in n.output}
    det = producer[graph.output[0].name]
    assert det.op_type == "Concat"  # boxes, scores and coefficients joined in float
    for name in det.input:
        assert producer[name].op_type != "DequantizeLinear", f"{name} feeds output0 from an int8 tensor"
    sigmoid = [n for n in graph.node if n.op_type == "Sigmoid" and "/act/" not in n.name]  # the class scores
    assert sigmoid and all(producer[n.input[0]].op_type != "DequantizeLinear" for n in sigmoid)
    convs = [n for n in graph.node if n.op_type == "Conv"]
    from_int8 = sum(
        producer.get(n.input[1]) is not None and producer[n.input[1]].op_type == "DequantizeLinear" for n in convs
    )
    assert from_int8 >= 0.9 * len(convs), f"only {from_int8} of {len(convs)} convolutions have int8 weights"


def test_both_backends_load_the_int8_file_and_name_its_precision(quantised):
    from harvest_perception.model import SegmentationModel

    f32, int8 = quantised
    ort = SegmentationModel(int8, intra_op_threads=1)
    assert ort.info.precision == "int8" and SegmentationModel(f32, intra_op_threads=1).info.precision == "f32"
    assert "int8" in ort.info.describe()
    det, proto = ort.run(np.zeros((1, 3, 320, 320), np.float32))
    assert det.dtype == np.float32 and proto.shape == (32, 80, 80)
    pytest.importorskip("openvino")
    from harvest_perception.model import OpenVINOModel

    ov = OpenVINOModel(f32, "CPU", "int8", threads=1)  # the float path: the INT8 file beside it is taken
    assert ov.path == int8 and ov.active_providers == ["OpenVINO:CPU:int8"]
    assert OpenVINOModel(int8, "CPU", "f32", threads=1).active_providers == ["OpenVINO:CPU:int8"]


def test_int8_without_the_quantised_file_says_how_to_make_it(model_320):
    pytest.importorskip("openvino")
    from harvest_perception.errors import ModelLoadError
    from harvest_perception.model import OpenVINOModel

    with pytest.raises(ModelLoadError, match="harvest export .* --int8"):
        OpenVINOModel(model_320, "CPU", "int8")


def test_calibration_images_spread_over_the_folder(tmp_path):
    from harvest_perception.train.quantize import calibration_images

    for i in range(10):
        (tmp_path / f"{i:02d}.jpg").write_bytes(b"")
    picked = [p.name for p in calibration_images(tmp_path, 3)]
    assert picked == ["00.jpg", "04.jpg", "09.jpg"]  # first, middle, last: not the first three scenes
    assert len(calibration_images(tmp_path, 50)) == 10
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="no .jpg"):
        calibration_images(tmp_path / "empty", 3)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"weights": "m.onnx"}, "int8"),  # an exported file with nothing to do
        ({"weights": "m.onnx", "int8": True, "output": "other.onnx"}, "output"),
        ({"weights": "m.onnx", "int8": True, "calibration_images": 0}, "calibration_images"),
        ({"weights": "m.onnx", "int8": True, "calibration_data": "no/such/folder"}, "calibration_data"),
        ({"weights": "w.pt", "output": "m.onnx"}, "model_id"),
    ],
)
def test_export_config_names_the_bad_field(kwargs, field):
    from harvest_perception.train.config import ExportConfig

    with pytest.raises(ConfigError, match=f"'{field}'"):
        ExportConfig(**kwargs)


def test_the_int8_card_carries_its_own_metrics_and_the_deltas_to_f32(quantised, tmp_path):
    from harvest_perception.train.model_card import ModelCardInputs, render_model_card

    def row(model: str, map50: float) -> dict:
        metrics = {"precision": 0.9, "recall": 0.8, "map50": map50, "map50_95": map50 / 2}
        return {
            "model": model,
            "dataset": "test",
            "split": "test",
            "images": 100,
            "mask": metrics,
            "box": metrics,
            "inference_ms": 30.0,
        }

    results = tmp_path / "results.json"
    results.write_text(json.dumps({"command": "harvest eval ...", "results": [row("m", 0.82), row("m.int8", 0.8)]}))
    card = render_model_card(ModelCardInputs("m.int8", quantised[1], None, results, "m.int8", baseline_name="m"))
    assert "| test | test | 100 | 0.900 | 0.800 | 0.800 | -0.020 | 0.400 | -0.010 |" in card
    assert "the INT8 model of `m.onnx`" in card and "2 images from" in card and "--int8" in card
    with pytest.raises(ValueError, match="training run"):  # a float model's card still needs its run
        render_model_card(ModelCardInputs("m", quantised[0], None, results, "m"))
