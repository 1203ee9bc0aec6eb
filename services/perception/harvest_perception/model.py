"""An Ultralytics-layout YOLO-seg ONNX model on onnxruntime: load, validate the layout, run.

The layout we accept (what ``YOLO(...).export(format="onnx")`` writes for a segmentation model):

- one input ``[1, 3, H, W]`` float32 (or float16), RGB in 0..1, letterboxed; a dynamic H/W is taken from the
  ``imgsz`` metadata;
- ``output1`` (rank 4) ``[1, nm, H/4, W/4]``: the mask prototypes (``nm`` is 32 for YOLO11-seg, 64 for the
  GDA-YOLO11 deep head);
- ``output0`` (rank 3) either ``[1, 4 + nc + nm, anchors]`` (boxes as cx, cy, w, h in input pixels, per-class
  scores after sigmoid, mask coefficients; NMS still to do) or, for end-to-end models (``end2end`` metadata,
  e.g. YOLO26), ``[1, max_det, 6 + nm]`` (x1, y1, x2, y2, score, class, coefficients; NMS done in the graph).

Everything else (class count, names, input size, ``nm``) is read from the file, so any number of classes and any
input size work. A file that does not fit is refused with a :class:`ModelLayoutError` saying what was found.
"""

from __future__ import annotations

import ast
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ModelLayoutError, ModelLoadError, ProviderError

__all__ = [
    "PROVIDER_ALIASES",
    "INT8_SUFFIX",
    "OPENVINO_PRECISIONS",
    "ModelInfo",
    "OpenVINOModel",
    "SegmentationModel",
    "int8_path",
    "parse_metadata",
    "resolve_providers",
]

log = logging.getLogger(__name__)

# Short names accepted on the command line and in config files.
PROVIDER_ALIASES = {
    "cpu": "CPUExecutionProvider",
    "cuda": "CUDAExecutionProvider",
    "tensorrt": "TensorrtExecutionProvider",
    "trt": "TensorrtExecutionProvider",
    "openvino": "OpenVINOExecutionProvider",
}
_ORT_FLOAT_TYPES = {"tensor(float)": np.float32, "tensor(float16)": np.float16}


@dataclass(frozen=True)
class ModelInfo:
    """What the runtime needs to know about a model, all read from the ONNX file."""

    path: str
    model_id: str
    input_name: str
    input_hw: tuple[int, int]  # the letterbox target (height, width)
    input_dtype: Any  # numpy dtype of the input tensor
    num_classes: int
    num_masks: int  # nm: mask coefficients per instance = prototype channels
    proto_hw: tuple[int, int]
    end2end: bool
    names: dict[int, str] = field(default_factory=dict)
    detections_name: str = "output0"
    protos_name: str = "output1"
    metadata: dict[str, str] = field(default_factory=dict)
    dynamic_input: bool = False  # the input's H and W are free: input_hw is only the default (metadata imgsz)

    def input_hw_for(self, size: int) -> tuple[int, int]:
        """The square letterbox target of ``size`` (0: the default ``input_hw``); only a dynamic input may change."""
        if size == 0 or (size, size) == self.input_hw:
            return self.input_hw
        if not self.dynamic_input:
            h, w = self.input_hw
            raise ModelLayoutError(
                f"{self.model_id}: the input is fixed at {w}x{h}; input size {size} needs a dynamic-input model "
                "(harvest export --dynamic)"
            )
        if size < 32 or size % 32:
            raise ModelLayoutError(f"{self.model_id}: input size {size} is not a positive multiple of 32")
        return (size, size)

    @property
    def precision(self) -> str:
        """``int8`` for a quantised file (``harvest export --int8`` writes the ``precision`` metadata), else the
        input's float type: ``f32`` or ``f16``."""
        if self.metadata.get("precision"):
            return self.metadata["precision"]
        return "f16" if np.dtype(self.input_dtype) == np.float16 else "f32"

    def class_name(self, class_id: int) -> str:
        return self.names.get(class_id, str(class_id))

    def describe(self) -> str:
        h, w = self.input_hw
        return (
            f"{self.model_id}: input {w}x{h}, {self.num_classes} classes, {self.num_masks} mask coefficients, "
            f"protos {self.proto_hw[1]}x{self.proto_hw[0]}"
            + (" (dynamic input: any multiple of 32)" if self.dynamic_input else "")
            + (", end-to-end (NMS in the graph)" if self.end2end else "")
            + (f", {self.precision}" if self.precision != "f32" else "")
        )


def _literal(value: str, key: str) -> Any:
    """Ultralytics writes Python literals (``{0: 'fruit'}``); our exporter writes JSON. Accept both."""
    try:
        return json.loads(value)
    except (json.JSONDecodeError, TypeError):
        pass
    try:
        return ast.literal_eval(value)
    except (ValueError, SyntaxError) as exc:
        raise ModelLayoutError(f"metadata '{key}' = {value!r} is neither JSON nor a Python literal") from exc


def parse_metadata(meta: dict[str, str]) -> dict[str, Any]:
    """Typed view of the custom metadata keys we use: names, imgsz, nm, task, end2end, model_id."""
    out: dict[str, Any] = {}
    if "names" in meta:
        names = _literal(meta["names"], "names")
        if isinstance(names, list):
            names = dict(enumerate(names))
        if not isinstance(names, dict):
            raise ModelLayoutError(f"metadata 'names' must be a dict or list, found {type(names).__name__}")
        try:
            out["names"] = {int(k): str(v) for k, v in names.items()}
        except (TypeError, ValueError) as exc:
            raise ModelLayoutError(f"metadata 'names' has a non-integer class id: {meta['names'][:80]!r}") from exc
    if "imgsz" in meta:
        imgsz = _literal(meta["imgsz"], "imgsz")
        if isinstance(imgsz, int):
            imgsz = [imgsz, imgsz]
        if not (isinstance(imgsz, (list, tuple)) and len(imgsz) == 2 and all(isinstance(v, int) for v in imgsz)):
            raise ModelLayoutError(f"metadata 'imgsz' must be [height, width], found {meta['imgsz']!r}")
        out["imgsz"] = (int(imgsz[0]), int(imgsz[1]))
    if "nm" in meta:
        try:
            out["nm"] = int(meta["nm"])
        except ValueError as exc:
            raise ModelLayoutError(f"metadata 'nm' must be an integer, found {meta['nm']!r}") from exc
    if "task" in meta:
        out["task"] = meta["task"]
    out["end2end"] = str(meta.get("end2end", "False")).strip().lower() == "true"
    if meta.get("model_id"):
        out["model_id"] = meta["model_id"]
    return out


def resolve_providers(requested: list[str] | tuple[str, ...], available: list[str] | None = None) -> list[str]:
    """Map short or full provider names to onnxruntime's, in order, with CPU appended as the fallback."""
    import onnxruntime as ort

    available = list(ort.get_available_providers() if available is None else available)
    providers: list[str] = []
    for name in requested:
        full = PROVIDER_ALIASES.get(name.lower(), name)
        if full not in available:
            raise ProviderError(
                f"execution provider '{name}' is not available in this onnxruntime "
                f"(installed: {', '.join(available)}); install onnxruntime-gpu / onnxruntime-openvino for it"
            )
        if full not in providers:
            providers.append(full)
    if "CPUExecutionProvider" not in providers:
        providers.append("CPUExecutionProvider")
    return providers


def _dim(d: Any) -> int | None:
    return d if isinstance(d, int) and d > 0 else None


def _shape_str(shape: list[Any]) -> str:
    return "[" + ", ".join(str(d) for d in shape) + "]"


def _validate(path: Path, session: Any) -> ModelInfo:
    """Check the session's inputs/outputs against the Ultralytics YOLO-seg layout; raise ModelLayoutError."""
    meta_raw = dict(session.get_modelmeta().custom_metadata_map)
    meta = parse_metadata(meta_raw)
    where = f"{path.name}:"
    if meta.get("task", "segment") != "segment":
        raise ModelLayoutError(f"{where} metadata task is '{meta['task']}', a segmentation model needs 'segment'")

    inputs = session.get_inputs()
    if len(inputs) != 1:
        found = ", ".join(f"{i.name} {_shape_str(i.shape)}" for i in inputs)
        raise ModelLayoutError(f"{where} expected one input [1, 3, H, W], found {len(inputs)}: {found}")
    inp = inputs[0]
    if inp.type not in _ORT_FLOAT_TYPES:
        raise ModelLayoutError(f"{where} input '{inp.name}' is {inp.type}, expected tensor(float) or tensor(float16)")
    if len(inp.shape) != 4 or _dim(inp.shape[1]) != 3 or _dim(inp.shape[0]) not in (1, None):
        raise ModelLayoutError(f"{where} input '{inp.name}' is {_shape_str(inp.shape)}, expected [1, 3, H, W]")
    h, w = _dim(inp.shape[2]), _dim(inp.shape[3])
    dynamic_input = h is None or w is None
    if dynamic_input:
        if "imgsz" not in meta:
            raise ModelLayoutError(
                f"{where} input '{inp.name}' has a dynamic size {_shape_str(inp.shape)} and no 'imgsz' metadata"
            )
        h, w = meta["imgsz"]
    elif "imgsz" in meta and meta["imgsz"] != (h, w):
        log.warning(
            "%s metadata imgsz %s differs from the input shape %dx%d; using the input shape", where, meta["imgsz"], h, w
        )
    assert h is not None and w is not None  # from the input shape or, when dynamic, the metadata
    if h % 32 or w % 32:
        log.warning("%s input %dx%d is not a multiple of 32", where, w, h)

    outputs = session.get_outputs()
    by_rank = {len(o.shape): o for o in outputs}
    found = ", ".join(f"{o.name} {_shape_str(o.shape)}" for o in outputs)
    if len(outputs) != 2 or set(by_rank) != {3, 4}:
        raise ModelLayoutError(
            f"{where} expected two outputs, detections [1, 4+nc+nm, anchors] and prototypes [1, nm, H/4, W/4], "
            f"found {len(outputs)}: {found}"
            + (" (a detection-only model? export a -seg model)" if len(outputs) == 1 else "")
        )
    det, proto = by_rank[3], by_rank[4]
    for o in (det, proto):
        if o.type not in _ORT_FLOAT_TYPES:
            raise ModelLayoutError(f"{where} output '{o.name}' is {o.type}, expected a float tensor")
    nm = _dim(proto.shape[1])
    if nm is None or _dim(proto.shape[0]) not in (1, None):
        raise ModelLayoutError(
            f"{where} prototypes '{proto.name}' are {_shape_str(proto.shape)}, expected [1, nm, H/4, W/4]"
        )
    if "nm" in meta and meta["nm"] != nm:
        raise ModelLayoutError(f"{where} metadata nm={meta['nm']} but prototypes '{proto.name}' have {nm} channels")
    mh, mw = _dim(proto.shape[2]) or h // 4, _dim(proto.shape[3]) or w // 4
    if (mh, mw) != (h // 4, w // 4):
        raise ModelLayoutError(
            f"{where} prototypes are {mw}x{mh}, expected a quarter of the {w}x{h} input ({w // 4}x{h // 4})"
        )

    end2end = meta["end2end"]
    rows = _dim(det.shape[1])
    cols = _dim(det.shape[2])
    names = meta.get("names", {})
    if end2end:
        if cols != 6 + nm:
            raise ModelLayoutError(
                f"{where} end-to-end detections '{det.name}' are {_shape_str(det.shape)}, expected [1, max_det, 6+{nm}]"
            )
        nc = len(names) if names else 0
        if nc == 0:
            raise ModelLayoutError(f"{where} an end-to-end model needs 'names' metadata to know its classes")
    else:
        if rows is None:
            raise ModelLayoutError(
                f"{where} detections '{det.name}' {_shape_str(det.shape)} have a dynamic channel count"
            )
        nc = rows - 4 - nm
        if nc < 1:
            raise ModelLayoutError(
                f"{where} detections '{det.name}' have {rows} channels; with nm={nm} mask coefficients that leaves "
                f"{nc} classes (expected 4 box + nc classes + nm coefficients, nc >= 1)"
            )
        if names and len(names) != nc:
            raise ModelLayoutError(
                f"{where} metadata names {len(names)} classes but detections '{det.name}' {_shape_str(det.shape)} "
                f"hold 4 + {nc} + {nm} channels"
            )
    model_id = meta.get("model_id") or path.stem
    return ModelInfo(
        path=str(path),
        model_id=model_id,
        input_name=inp.name,
        input_hw=(h, w),
        input_dtype=_ORT_FLOAT_TYPES[inp.type],
        num_classes=nc,
        num_masks=nm,
        proto_hw=(mh, mw),
        end2end=end2end,
        dynamic_input=dynamic_input,
        names=names or {i: str(i) for i in range(nc)},
        detections_name=det.name,
        protos_name=proto.name,
        metadata=meta_raw,
    )


class SegmentationModel:
    """An onnxruntime session for a validated YOLO-seg model.

    ``run(x)`` takes the ``[1, 3, H, W]`` input and returns ``(detections, protos)`` as float32 arrays without the
    batch dimension. On the CPU provider the outputs are bound to buffers allocated once (IO binding), so a frame
    allocates nothing; the arrays returned are overwritten by the next call.
    """

    def __init__(
        self,
        path: str | Path,
        providers: list[str] | tuple[str, ...] = ("cpu",),
        intra_op_threads: int = 0,
        inter_op_threads: int = 1,
    ) -> None:
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelLoadError(f"model file not found: {self.path}")
        self.providers = resolve_providers(list(providers))
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = intra_op_threads
        opts.inter_op_num_threads = inter_op_threads
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        opts.log_severity_level = 3
        try:
            self.session = ort.InferenceSession(str(self.path), opts, providers=self.providers)
        except Exception as exc:  # onnxruntime raises its own Fail/InvalidProtobuf/... types
            raise ModelLoadError(f"onnxruntime cannot load {self.path}: {type(exc).__name__}: {exc}") from exc
        self.info = _validate(self.path, self.session)
        self.active_providers = list(self.session.get_providers())
        # On the CPU, outputs go to buffers allocated once per input shape (IO binding); a dynamic-input model
        # gets one binding per size it runs at, made from the shapes of its first run at that size.
        self._bind = self.active_providers[0] == "CPUExecutionProvider"
        self._bindings: dict[tuple[int, ...], tuple[Any, dict[str, np.ndarray]]] = {}
        log.info("loaded %s on %s", self.info.describe(), ", ".join(self.active_providers))

    def _binding_for(self, shape: tuple[int, ...], out_shapes: dict[str, tuple[int, ...]]):
        types = {o.name: _ORT_FLOAT_TYPES[o.type] for o in self.session.get_outputs()}
        outputs = {n: np.empty(s, types[n]) for n, s in out_shapes.items()}
        binding = self.session.io_binding()
        for name, buf in outputs.items():
            binding.bind_output(name, "cpu", 0, buf.dtype, list(buf.shape), buf.ctypes.data)
        self._bindings[shape] = (binding, outputs)
        return self._bindings[shape]

    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        info = self.info
        bound = self._bindings.get(x.shape) if self._bind else None
        if bound is not None:
            binding, outputs = bound
            x = np.ascontiguousarray(x)
            binding.bind_input(info.input_name, "cpu", 0, x.dtype, list(x.shape), x.ctypes.data)
            self.session.run_with_iobinding(binding)
            det, proto = outputs[info.detections_name], outputs[info.protos_name]
        else:
            det, proto = self.session.run([info.detections_name, info.protos_name], {info.input_name: x})
            if self._bind:  # from the next frame of this shape on, into buffers of their own
                self._binding_for(x.shape, {info.detections_name: det.shape, info.protos_name: proto.shape})
        if det.dtype != np.float32:
            det, proto = det.astype(np.float32), proto.astype(np.float32)
        return det[0], proto[0]


OPENVINO_PRECISIONS = ("f32", "bf16", "f16", "int8")
INT8_SUFFIX = ".int8.onnx"  # harvest export --int8 writes NAME.int8.onnx beside NAME.onnx


def int8_path(f32_path: Path) -> Path:
    """``models/yolo11n.onnx`` -> ``models/yolo11n.int8.onnx``; an INT8 path is returned as it is."""
    if f32_path.name.endswith(INT8_SUFFIX):
        return f32_path
    return f32_path.with_name(f32_path.name.removesuffix(".onnx") + INT8_SUFFIX)


class OpenVINOModel(SegmentationModel):
    """The same validated model run by OpenVINO (``pip install 'harvest-perception[openvino]'``).

    The ONNX file is validated exactly as for onnxruntime (same metadata, same output layout), then compiled by
    OpenVINO for ``device`` (CPU, GPU, NPU) at ``precision``: ``f32``, or ``bf16`` / ``f16`` (faster on CPUs
    and GPUs that have them; measure the accuracy of each precision before trusting it, docs/perception.md).
    ``run`` has the onnxruntime model's contract: float32 ``(detections, protos)`` without the batch axis.
    """

    def __init__(self, path: str | Path, device: str = "CPU", precision: str = "f32", threads: int = 0) -> None:  # noqa: D107 - documented on the class
        import onnxruntime as ort

        self.path = Path(path)
        if precision not in OPENVINO_PRECISIONS:
            raise ModelLoadError(f"openvino precision '{precision}' is not one of {', '.join(OPENVINO_PRECISIONS)}")
        if precision == "int8":
            self.path = int8_path(self.path)
            if not self.path.is_file():
                raise ModelLoadError(
                    f"openvino precision int8 needs the quantised {self.path.name} beside {Path(path).name}: "
                    f"harvest export {path} --int8"
                )
        if not self.path.is_file():
            raise ModelLoadError(f"model file not found: {self.path}")
        try:
            import openvino as ov
        except ImportError as exc:
            raise ModelLoadError(
                "the openvino backend needs OpenVINO: pip install 'harvest-perception[openvino]'"
            ) from exc
        try:  # validation only (metadata, layout): the CPU provider, no inference
            meta_session = ort.InferenceSession(str(self.path), providers=["CPUExecutionProvider"])
        except Exception as exc:
            raise ModelLoadError(f"cannot load {self.path}: {type(exc).__name__}: {exc}") from exc
        self.info = _validate(self.path, meta_session)
        del meta_session
        if precision == "int8" and self.info.precision != "int8":
            raise ModelLoadError(f"{self.path} has no precision=int8 metadata: not written by harvest export --int8")
        if self.info.precision == "int8":
            precision = "int8"  # an INT8 file given as the model runs as what it is
        core = ov.Core()
        # int8: the quantised convolutions run in int8 whatever the hint; the float remainder (SiLU, head
        # decoding) in f32, as onnxruntime runs it
        hint = "f32" if precision == "int8" else precision
        config: dict[str, Any] = {"INFERENCE_PRECISION_HINT": hint, "PERFORMANCE_HINT": "LATENCY"}
        if threads:
            config["INFERENCE_NUM_THREADS"] = int(threads)
        # Compiled per input shape, each with the shape fixed: a dynamic-input file compiled as it is gets OpenVINO's
        # dynamic-shape kernels, whose bf16 boxes moved 6.7 % where the static ones move 3 % (test_backend_parity).
        self._core, self._device, self._config = core, device, config
        self._ov_model = core.read_model(str(self.path))
        self._ov_dynamic = self._ov_model.inputs[0].get_partial_shape().is_dynamic  # before any reshape
        self._requests: dict[tuple[int, ...], Any] = {}
        self._request_for((1, 3, *self.info.input_hw))  # the default size at start: a bad device fails here
        self.active_providers = [f"OpenVINO:{device}:{precision}"]
        self._bind = False
        self._bindings = {}
        self.session = None
        log.info("loaded %s on %s", self.info.describe(), self.active_providers[0])

    def _request_for(self, shape: tuple[int, ...]):
        request = self._requests.get(shape)
        if request is None:
            try:
                if self._ov_dynamic:
                    self._ov_model.reshape({self.info.input_name: list(shape)})
                compiled = self._core.compile_model(self._ov_model, self._device, self._config)
            except Exception as exc:
                raise ModelLoadError(f"openvino cannot compile {self.path} for {self._device}: {exc}") from exc
            request = self._requests[shape] = compiled.create_infer_request()
        return request

    def run(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        info = self.info
        request = self._request_for(tuple(x.shape))
        request.infer({info.input_name: np.ascontiguousarray(x)})
        det = request.get_tensor(info.detections_name).data
        proto = request.get_tensor(info.protos_name).data
        if det.dtype != np.float32:
            det, proto = det.astype(np.float32), proto.astype(np.float32)
        return det[0], proto[0]
