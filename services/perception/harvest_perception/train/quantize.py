"""INT8 post-training quantisation of an exported YOLO-seg ONNX (``harvest export --int8``).

onnxruntime's static quantisation in QDQ format: activations calibrated on dataset images letterboxed exactly as
the perception service does (``harvest_perception.preprocess``), weights per output channel, symmetric int8. The
QDQ file runs on onnxruntime's CPU kernels and is read by OpenVINO as an int8 model, so one file serves both
backends.

The head's decoding (DFL softmax, anchor arithmetic, strides, the concat of boxes in input pixels with 0..1 scores
and mask coefficients) stays float: quantising one tensor that holds values up to the image size beside class
scores would round every score to a few levels. Only the convolutions and what feeds them are quantised.
"""

from __future__ import annotations

import json
import logging
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from harvest_perception.model import INT8_SUFFIX, int8_path

__all__ = [
    "CALIBRATION_SUFFIXES",
    "INT8_SUFFIX",
    "QuantizationReport",
    "calibration_images",
    "head_decode_nodes",
    "int8_path",
    "quantize_int8",
]

LOG = logging.getLogger(__name__)
CALIBRATION_SUFFIXES = (".jpg", ".jpeg", ".png")
# Only these are quantised: the convolutions carry nearly all of the compute; element-wise ops between them
# (SiLU's Sigmoid and Mul, the C2f/C3k2 adds and concats) run in float on the dequantised tensors.
QUANTISED_OPS = ("Conv", "ConvTranspose", "MatMul")


def calibration_images(folder: Path, count: int) -> list[Path]:
    """``count`` images spread evenly over the sorted folder (the dataset is rendered scene by scene, so the first
    N would all come from a few scenes)."""
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in CALIBRATION_SUFFIXES)
    if not files:
        raise FileNotFoundError(f"no {'/'.join(CALIBRATION_SUFFIXES)} images in {folder}")
    if count >= len(files):
        return files
    idx = np.linspace(0, len(files) - 1, count).round().astype(int)
    return [files[i] for i in idx]


class _Reader:
    """onnxruntime's ``CalibrationDataReader`` protocol over letterboxed images (one at a time, little memory)."""

    def __init__(self, images: list[Path], input_name: str, input_hw: tuple[int, int]) -> None:
        self.images, self.input_name, self.input_hw = images, input_name, input_hw
        self._it: Iterator[dict[str, np.ndarray]] = self._batches()

    def _batches(self) -> Iterator[dict[str, np.ndarray]]:
        import cv2

        from harvest_perception.preprocess import Letterbox

        letterbox = Letterbox(self.input_hw)
        for path in self.images:
            bgr = cv2.imread(str(path))
            if bgr is None:
                raise ValueError(f"calibration image {path} cannot be read")
            x, _ = letterbox(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            yield {self.input_name: np.array(x, np.float32)}  # a copy: the letterbox reuses its buffer

    def get_next(self) -> dict[str, np.ndarray] | None:
        return next(self._it, None)

    def rewind(self) -> None:
        self._it = self._batches()


def head_decode_nodes(model: Any) -> list[str]:
    """Names of the nodes that decode the head's outputs: every node of the module that produces the graph outputs
    (``/model.23/`` for YOLO11n-seg) outside its convolution branches (``cv2`` boxes, ``cv3`` classes, ``cv4`` mask
    coefficients) and its prototype network (``proto``). Ultralytics names nodes by module path; a graph without
    those names gets an empty list (everything quantisable is quantised)."""
    producers = {o: n for n in model.graph.node for o in n.output}
    prefixes = set()
    for out in model.graph.output:
        parts = producers[out.name].name.split("/")
        if len(parts) > 2 and parts[1].startswith("model."):
            prefixes.add(f"/{parts[1]}/")
    keep = ("cv2", "cv3", "cv4", "proto")
    return [
        n.name
        for n in model.graph.node
        for p in prefixes
        if n.name.startswith(p) and n.name[len(p) :].split("/")[0].split(".")[0] not in keep
    ]


@dataclass(frozen=True)
class QuantizationReport:
    path: Path
    calibration_images: int
    excluded_nodes: int
    quantised_nodes: int


def quantize_int8(f32_path: Path, images: list[Path], output: Path | None = None) -> QuantizationReport:
    """Write the INT8 QDQ model of ``f32_path`` to ``output`` (default :func:`int8_path`), calibrated on
    ``images``, with the float model's metadata plus ``precision`` = ``int8`` and a ``quantization`` record."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    from harvest_perception.model import SegmentationModel
    from harvest_perception.train.export import _write_metadata

    output = output or int8_path(f32_path)
    info = SegmentationModel(f32_path, intra_op_threads=1).info  # validates the layout before any work
    float_model = onnx.load(str(f32_path))
    meta = {p.key: p.value for p in float_model.metadata_props}
    excluded = head_decode_nodes(float_model)
    with tempfile.TemporaryDirectory() as tmp:
        prepared = Path(tmp) / "prepared.onnx"
        # shape inference and constant folding as onnxruntime recommends before quantisation; node names survive
        quant_pre_process(str(f32_path), str(prepared), skip_symbolic_shape=True)
        LOG.info(
            "calibrating %s on %d images (%d head-decoding nodes left float)", f32_path, len(images), len(excluded)
        )
        quantize_static(
            str(prepared),
            str(output),
            _Reader(images, info.input_name, info.input_hw),
            quant_format=QuantFormat.QDQ,
            op_types_to_quantize=list(QUANTISED_OPS),
            per_channel=True,
            activation_type=QuantType.QUInt8,  # uint8 activations: what OpenVINO compiles (int8 ones fail in its CPU plugin)
            weight_type=QuantType.QInt8,
            nodes_to_exclude=excluded,
            calibrate_method=CalibrationMethod.MinMax,
            extra_options={"ActivationSymmetric": False, "WeightSymmetric": True},
        )
    quantised = sum(n.op_type == "QuantizeLinear" for n in onnx.load(str(output)).graph.node)
    record = {
        "method": "onnxruntime quantize_static QDQ, MinMax calibration, uint8 activations, per-channel symmetric int8 weights",
        "ops": list(QUANTISED_OPS),
        "calibration_images": len(images),
        "calibration_data": str(images[0].parent),
        "float_model": f32_path.name,
    }
    _write_metadata(output, {**meta, "precision": "int8", "quantization": json.dumps(record)})
    LOG.info("wrote %s (%d QuantizeLinear nodes)", output, quantised)
    return QuantizationReport(output, len(images), len(excluded), quantised)
