"""Offline training of a tiny run, ONNX export with metadata, and ONNX-vs-torch agreement."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from tests.perception.train.conftest import IMGSZ

pytestmark = pytest.mark.slow  # trains then exports to ONNX (about 10 s)


def test_one_training_iteration_runs_without_network(offline_run):
    run, attempts, criteria = offline_run
    assert attempts == [], f"training tried to reach the network: {attempts}"
    assert criteria == ["AsymmetricSegmentationLoss"]  # one iteration, with the paper's mask loss
    assert (run / "weights" / "last.pt").is_file() and (run / "weights" / "best.pt").is_file()
    assert (run / "results.csv").is_file() and (run / "harvest_run.json").is_file()
    info = json.loads((run / "harvest_run.json").read_text())
    assert info["data_hash"].startswith("sha256:") and info["config"]["optimizer"] == "SGD"


def test_checkpoint_keeps_the_paper_hyper_parameters(offline_run):
    from ultralytics.nn.tasks import load_checkpoint

    model, ckpt = load_checkpoint(offline_run[0] / "weights" / "last.pt")
    args = ckpt["train_args"]
    assert (args["optimizer"], args["lr0"], args["momentum"], args["weight_decay"], args["batch"]) == (
        "SGD",
        0.01,
        0.937,
        0.0005,
        8,
    )
    assert args["pretrained"] is False and args["amp"] is False
    assert type(model).__module__ == "harvest_perception.train.model"


@pytest.fixture(scope="module")
def exported(offline_run, tmp_path_factory):
    from harvest_perception.train.config import ExportConfig
    from harvest_perception.train.export import export_onnx

    out = tmp_path_factory.mktemp("export") / "gda-tiny.onnx"
    return export_onnx(ExportConfig(weights=offline_run[0] / "weights" / "best.pt", output=out, model_id="gda-tiny"))


def test_onnx_metadata(exported, offline_run):
    from harvest_perception.train.export import REQUIRED_METADATA, read_onnx_metadata

    meta = read_onnx_metadata(exported)
    assert set(REQUIRED_METADATA) <= set(meta)
    assert json.loads(meta["names"]) == {"0": "citrus"}
    assert json.loads(meta["imgsz"]) == [IMGSZ, IMGSZ]
    assert meta["nm"] == "64" and meta["task"] == "segment" and meta["model_id"] == "gda-tiny"
    assert meta["data_hash"] == json.loads((offline_run[0] / "harvest_run.json").read_text())["data_hash"]


def test_onnx_matches_torch_on_a_fixed_input(exported, offline_run):
    import onnxruntime as ort
    from ultralytics.nn.tasks import load_checkpoint

    model = load_checkpoint(offline_run[0] / "weights" / "best.pt")[0].float().fuse().eval()
    x = torch.rand(1, 3, IMGSZ, IMGSZ, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        (y, proto), _ = model(x)
    session = ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    out0, out1 = session.run(None, {session.get_inputs()[0].name: x.numpy()})
    assert out0.shape == tuple(y.shape) == (1, 4 + 1 + 64, 84) and out1.shape == tuple(proto.shape)
    np.testing.assert_allclose(out0, y.numpy(), rtol=1e-3, atol=1e-3)
    np.testing.assert_allclose(out1, proto.numpy(), rtol=1e-3, atol=1e-4)


def test_ultralytics_still_loads_the_onnx(exported, tiny_data):
    from ultralytics import YOLO

    results = YOLO(str(exported), task="segment").predict(
        str(tiny_data.parent / "images" / "val" / "000.png"), imgsz=IMGSZ, verbose=False
    )
    assert results[0].names == {0: "citrus"}


def test_a_dynamic_export_runs_at_any_size_and_equals_the_fixed_one(exported, offline_run, tmp_path):
    import onnxruntime as ort

    from harvest_perception.model import SegmentationModel
    from harvest_perception.train.config import ExportConfig
    from harvest_perception.train.export import export_onnx, onnx_input_shape, read_onnx_metadata

    dyn = export_onnx(
        ExportConfig(
            weights=offline_run[0] / "weights" / "best.pt", output=tmp_path / "d.onnx", model_id="d", dynamic=True
        )
    )
    assert onnx_input_shape(dyn)[2:] == ["height", "width"] and onnx_input_shape(exported)[2:] == [IMGSZ, IMGSZ]
    assert json.loads(read_onnx_metadata(dyn)["imgsz"]) == [IMGSZ, IMGSZ]  # the default size the service uses
    info = SegmentationModel(dyn, intra_op_threads=1).info
    assert info.dynamic_input and info.input_hw == (IMGSZ, IMGSZ)
    fixed = ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    free = ort.InferenceSession(str(dyn), providers=["CPUExecutionProvider"])
    x = np.random.default_rng(0).random((1, 3, IMGSZ, IMGSZ), np.float32)
    for a, b in zip(fixed.run(None, {"images": x}), free.run(None, {"images": x}), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5)
    big = free.run(None, {"images": np.zeros((1, 3, IMGSZ + 32, IMGSZ + 64), np.float32)})
    assert big[1].shape[2:] == ((IMGSZ + 32) // 4, (IMGSZ + 64) // 4)
