"""The OpenVINO backend gives the onnxruntime backend's masks on the committed model (issue 19, item 1)."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_perception.config import MODELS_DIR, PerceptionConfig
from harvest_perception.segment import Segmenter, SegmentOptions

pytest.importorskip("openvino")

MODEL = MODELS_DIR / "gda-yolo11n.onnx"


def _frame(seed: int = 0) -> np.ndarray:
    import cv2

    rng = np.random.default_rng(seed)
    img = np.full((480, 640, 3), (40, 90, 40), np.uint8)
    img += rng.integers(0, 20, img.shape, dtype=np.uint8)
    for x, y, r in ((200, 220, 40), (420, 250, 36), (320, 120, 30)):
        cv2.circle(img, (x, y), r, (245, 150, 20), -1)
    return img


@pytest.mark.slow  # compiles an OpenVINO model (about 2.5 s)
def test_openvino_f32_matches_onnxruntime():
    from harvest_perception.model import OpenVINOModel

    opts = SegmentOptions(conf=0.05)
    ort_seg = Segmenter(MODEL, opts, intra_op_threads=1)
    ov_seg = Segmenter(OpenVINOModel(MODEL, "CPU", "f32", threads=1), opts)
    assert ov_seg.model.active_providers == ["OpenVINO:CPU:f32"]
    x, _ = ort_seg.new_letterbox()(_frame())
    d_ort, p_ort = ort_seg.model.run(x)
    d_ov, p_ov = ov_seg.model.run(x)
    d_ort, p_ort = d_ort.copy(), p_ort.copy()
    assert d_ov.shape == d_ort.shape and p_ov.shape == p_ort.shape
    assert np.max(np.abs(d_ov - d_ort)) < 0.05 * max(1.0, float(np.max(np.abs(d_ort))))
    # at the default size, and at other sizes of the dynamic-input model (one compiled shape each)
    for size in (None, 320, 384, 320):
        a, b = ort_seg.segment(_frame(), size), ov_seg.segment(_frame(), size)
        assert len(a) == len(b)
        for i, j in zip(a, b, strict=True):
            assert np.allclose(i.box, j.box, atol=1.0) and abs(i.score - j.score) < 0.01
    assert sorted(ov_seg.model._requests) == [(1, 3, 320, 320), (1, 3, 384, 384), (1, 3, 480, 480)]


def test_the_service_config_selects_the_backend_and_names_bad_values():
    from harvest_core.errors import ConfigError
    from harvest_perception.service import build_segmenter

    seg = build_segmenter(PerceptionConfig(backend="openvino", intra_op_threads=1))
    assert seg.model.active_providers[0].startswith("OpenVINO:CPU")
    with pytest.raises(ConfigError, match="backend"):
        PerceptionConfig(backend="tflite")
    with pytest.raises(ConfigError, match="openvino_precision"):
        PerceptionConfig(openvino_precision="int4")
    with pytest.raises(ConfigError, match="backend"):
        build_segmenter(PerceptionConfig(backend="openvino", openvino_device="NOSUCHDEVICE"))


@pytest.mark.slow  # compiles OpenVINO models (about 2.5 s)
def test_the_service_runs_the_int8_file_beside_the_model_and_refuses_when_there_is_none(tmp_path):
    import shutil

    from harvest_core.errors import ConfigError
    from harvest_perception.service import build_segmenter

    seg = build_segmenter(
        PerceptionConfig(backend="openvino", openvino_precision="int8", model="yolo11n.onnx", intra_op_threads=1)
    )
    assert seg.model.active_providers == ["OpenVINO:CPU:int8"] and seg.info.precision == "int8"
    assert seg.info.path.endswith("yolo11n.int8.onnx")
    lone = tmp_path / "lone.onnx"
    shutil.copyfile(MODEL, lone)
    with pytest.raises(ConfigError, match="harvest export .*lone.onnx --int8"):
        build_segmenter(PerceptionConfig(backend="openvino", openvino_precision="int8", model=str(lone)))
