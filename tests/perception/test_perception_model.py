"""Model loading: layouts read from the ONNX file, and files that do not fit refused with what was found."""

from __future__ import annotations

from pathlib import Path

import pytest

from harvest_perception.errors import ModelLayoutError, ModelLoadError, ProviderError
from harvest_perception.model import SegmentationModel, parse_metadata, resolve_providers

pytest.importorskip("onnx")
from tests.perception.seg_models import make_constant_onnx  # noqa: E402


def _model(tmp_path: Path, name: str = "m.onnx", **kw) -> Path:
    kw.setdefault("outputs", {"output0": (1, 4 + 1 + 32, 84), "output1": (1, 32, 16, 16)})
    return make_constant_onnx(tmp_path / name, **kw)


def test_layout_read_from_the_file(tmp_path):
    path = _model(
        tmp_path,
        outputs={"output0": (1, 4 + 3 + 64, 84), "output1": (1, 64, 16, 24)},
        input_shape=(1, 3, 64, 96),
        metadata={"names": "{0: 'orange', 1: 'leaf', 2: 'branch'}", "model_id": "gda-test"},
    )
    info = SegmentationModel(path).info
    assert (info.num_classes, info.num_masks, info.input_hw, info.proto_hw) == (3, 64, (64, 96), (16, 24))
    assert info.names == {0: "orange", 1: "leaf", 2: "branch"} and info.model_id == "gda-test"
    assert not info.end2end


def test_class_count_from_channels_without_names(tmp_path):
    info = SegmentationModel(
        _model(tmp_path, outputs={"output0": (1, 4 + 5 + 32, 84), "output1": (1, 32, 16, 16)})
    ).info
    assert info.num_classes == 5 and info.names[4] == "4" and info.model_id == "m"


def test_dynamic_input_takes_imgsz_metadata(tmp_path):
    path = _model(tmp_path, input_shape=(1, 3, "h", "w"), metadata={"imgsz": "[64, 64]"})
    assert SegmentationModel(path).info.input_hw == (64, 64)
    with pytest.raises(ModelLayoutError, match="dynamic size .* no 'imgsz'"):
        SegmentationModel(_model(tmp_path, "d.onnx", input_shape=(1, 3, "h", "w")))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        (
            {"outputs": {"output0": (1, 37, 84)}},
            r"expected two outputs.*found 1: output0 \[1, 37, 84\].*detection-only",
        ),
        ({"outputs": {"output0": (1, 37, 84), "output1": (1, 32, 16, 16), "extra": (1, 2, 3)}}, "found 3"),
        ({"outputs": {"output0": (1, 36, 84), "output1": (1, 32, 16, 16)}}, "36 channels; with nm=32 .* 0 classes"),
        (
            {
                "outputs": {"output0": (1, 37, 84), "output1": (1, 32, 16, 16)},
                "metadata": {"names": "{0: 'a', 1: 'b'}"},
            },
            r"names 2 classes but detections 'output0' \[1, 37, 84\] hold 4 \+ 1 \+ 32",
        ),
        ({"outputs": {"output0": (1, 37, 84), "output1": (1, 32, 32, 32)}}, "prototypes are 32x32, expected a quarter"),
        ({"input_shape": (1, 1, 64, 64)}, r"input 'images' is \[1, 1, 64, 64\], expected \[1, 3, H, W\]"),
        ({"metadata": {"task": "detect"}}, "task is 'detect'"),
        ({"metadata": {"nm": "64"}}, "metadata nm=64 but prototypes 'output1' have 32 channels"),
        ({"metadata": {"names": "not a literal {"}}, "neither JSON nor a Python literal"),
        (
            {
                "outputs": {"output0": (1, 300, 6 + 16), "output1": (1, 32, 16, 16)},
                "metadata": {"end2end": "True", "names": "{0: 'a'}"},
            },
            r"end-to-end detections 'output0' are \[1, 300, 22\], expected \[1, max_det, 6\+32\]",
        ),
    ],
)
def test_bad_layouts_refused_with_what_was_found(tmp_path, kwargs, message):
    with pytest.raises(ModelLayoutError, match=message):
        SegmentationModel(_model(tmp_path, **kwargs))


def test_non_float_input_refused(tmp_path):
    from onnx import TensorProto

    with pytest.raises(ModelLayoutError, match=r"tensor\(uint8\)"):
        SegmentationModel(_model(tmp_path, input_type=TensorProto.UINT8))


def test_missing_or_corrupt_file(tmp_path):
    with pytest.raises(ModelLoadError, match="not found"):
        SegmentationModel(tmp_path / "none.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"this is not a protobuf")
    with pytest.raises(ModelLoadError, match="onnxruntime cannot load"):
        SegmentationModel(bad)


def test_providers():
    assert resolve_providers(["cpu"]) == ["CPUExecutionProvider"]
    assert resolve_providers(["cuda", "cpu"], available=["CUDAExecutionProvider", "CPUExecutionProvider"]) == [
        "CUDAExecutionProvider",
        "CPUExecutionProvider",
    ]
    assert resolve_providers(["openvino"], available=["OpenVINOExecutionProvider", "CPUExecutionProvider"])[-1] == (
        "CPUExecutionProvider"
    )
    with pytest.raises(ProviderError, match="'tensorrt' is not available .*installed: CPUExecutionProvider"):
        resolve_providers(["tensorrt"], available=["CPUExecutionProvider"])


def test_metadata_formats():
    ultra = parse_metadata({"names": "{0: 'orange'}", "imgsz": "[320, 320]", "end2end": "False"})
    ours = parse_metadata({"names": '{"0": "orange"}', "imgsz": "[320, 320]", "nm": "64"})
    assert ultra["names"] == ours["names"] == {0: "orange"}
    assert ultra["imgsz"] == (320, 320) and ours["nm"] == 64 and not ultra["end2end"]
    assert parse_metadata({"names": "['a', 'b']"})["names"] == {0: "a", 1: "b"}
    with pytest.raises(ModelLayoutError, match="imgsz"):
        parse_metadata({"imgsz": "[1, 2, 3]"})
