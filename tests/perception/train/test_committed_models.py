"""The committed ONNX models carry the metadata the perception service reads and were trained alike."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

MODELS = Path(__file__).resolve().parents[3] / "services/perception/harvest_perception/models"
EXPECTED = {"gda-yolo11n": 64, "yolo11n": 32}  # model id -> mask coefficients


@pytest.fixture(scope="module")
def metadata() -> dict[str, dict[str, str]]:
    from harvest_perception.train.export import read_onnx_metadata

    missing = [m for m in EXPECTED if not (MODELS / f"{m}.onnx").is_file()]
    if missing:
        pytest.fail(f"committed models missing: {missing}")
    return {m: read_onnx_metadata(MODELS / f"{m}.onnx") for m in EXPECTED}


def test_metadata_and_model_cards(metadata):
    from harvest_perception.train.export import REQUIRED_METADATA

    for model_id, meta in metadata.items():
        assert set(REQUIRED_METADATA) <= set(meta)
        assert meta["model_id"] == model_id and meta["task"] == "segment"
        assert int(meta["nm"]) == EXPECTED[model_id] and json.loads(meta["names"]) == {"0": "citrus"}
        card = (MODELS / f"{model_id}.md").read_text()
        assert meta["data_hash"] in card and "harvest train" in card


def test_same_data_and_input_size(metadata):
    a, b = metadata.values()
    assert a["data_hash"] == b["data_hash"] and a["imgsz"] == b["imgsz"]


def test_models_run_on_onnxruntime(metadata):
    import onnxruntime as ort

    for model_id, meta in metadata.items():
        h, w = json.loads(meta["imgsz"])
        session = ort.InferenceSession(str(MODELS / f"{model_id}.onnx"), providers=["CPUExecutionProvider"])
        out0, out1 = session.run(None, {session.get_inputs()[0].name: np.zeros((1, 3, h, w), np.float32)})
        assert out0.shape[1] == 4 + 1 + EXPECTED[model_id] and out1.shape == (1, EXPECTED[model_id], h // 4, w // 4)
