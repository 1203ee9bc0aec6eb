"""Typed configuration of the perception service (``[perception]`` TOML table, ``HARVEST_PERCEPTION__*`` env)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated

from harvest_core.config import KEY_CHUNK, NON_NEGATIVE, POSITIVE, UNIT, Check, OneOf, Range, ServiceConfig
from harvest_core.errors import ConfigError

from .model import OPENVINO_PRECISIONS, PROVIDER_ALIASES
from .segment import MASK_CODECS, SegmentOptions

__all__ = [
    "DEFAULT_MODEL",
    "MODELS_DIR",
    "MODEL_HELP",
    "PERCEPTION_MODES",
    "PerceptionConfig",
    "model_not_found",
    "packaged_models",
    "resolve_model_path",
]

MODELS_DIR = Path(__file__).resolve().parent / "models"
DEFAULT_MODEL = "gda-yolo11n.onnx"  # shipped as package data once trained
PERCEPTION_MODES = ("model", "oracle")
BACKENDS = ("auto", "onnxruntime", "openvino")


def _providers(names: list[str]) -> bool:
    return all(p.lower() in PROVIDER_ALIASES or p.endswith("ExecutionProvider") for p in names)


MODEL_HELP = (
    "ONNX file, or the id of a packaged model (gda-yolo11n, yolo11n, gda-yolo11n.int8, ...; "
    "default: the packaged GDA-YOLO11n)"
)


def packaged_models() -> list[str]:
    """The ids of the models installed under ``harvest_perception/models/`` (their file stems)."""
    return sorted(p.stem for p in MODELS_DIR.glob("*.onnx")) if MODELS_DIR.is_dir() else []


def resolve_model_path(model: str | Path) -> Path:
    """The ONNX file a ``--model`` value names, the one resolver of every command that takes a model (``run
    perception``, ``segment``, ``photo-check``, ``reinfer``): '' is the packaged default; an existing file is
    itself; otherwise a file name (``yolo11n.onnx``) or a model id (``yolo11n``, as ``yolo`` takes
    ``yolo11n.pt``) under the packaged ``models/`` folder. A value that names nothing comes back as given:
    :func:`model_not_found` says why."""
    model = str(model)
    if not model:
        return MODELS_DIR / DEFAULT_MODEL
    path = Path(model).expanduser()
    if path.is_file() or path.is_absolute() or len(path.parts) > 1:
        return path
    for candidate in (MODELS_DIR / model, MODELS_DIR / f"{model}.onnx"):
        if candidate.is_file():
            return candidate
    return path


def model_not_found(model: str | Path) -> str:
    """What to tell a user whose ``--model`` value names no file and no packaged model."""
    if not str(model):
        return f"the packaged default model {MODELS_DIR / DEFAULT_MODEL} is not installed; give --model PATH"
    ids = ", ".join(packaged_models()) or "none installed"
    return f"no such ONNX file or packaged model id: {model} (packaged models: {ids})"


@dataclass
class PerceptionConfig(ServiceConfig):
    """Amodal segmentation of one camera's RGB-D stream."""

    # model: run the ONNX model on camera frames; oracle (simulation only): republish the simulator's
    # ground-truth masks (harvest_perception/oracle.py)
    mode: Annotated[str, OneOf(PERCEPTION_MODES)] = "model"
    oracle_wait_s: Annotated[float, POSITIVE] = (
        10.0  # oracle: how long to look for a simulator before refusing to start
    )
    model: str = field(
        default="",
        metadata={"help": MODEL_HELP},
    )
    camera_id: Annotated[str, KEY_CHUNK] = "wrist"
    # One service, many cameras (harvest_perception/cameras.py): CAMERA (this robot's), ROBOT/CAMERA, or a key
    # expression harvest/ROBOT/camera/CAMERA/rgbd with '*' chunks; the newest frame per camera, served in turn,
    # masks to each robot's own key. Empty: camera_id alone.
    camera_ids: list[str] = field(
        default_factory=list, metadata={"help": "cameras served: CAMERA, ROBOT/CAMERA or harvest/*/camera/*/rgbd"}
    )
    # a key expression's cameras: at most this many (a flood of ids cannot grow the store)
    max_cameras: Annotated[int, Range(ge=1)] = 16
    providers: Annotated[
        list[str],
        Check(bool, "at least one execution provider (e.g. cpu)"),
        Check(_providers, f"of {', '.join(sorted(PROVIDER_ALIASES))} or onnxruntime names"),
    ] = field(
        default_factory=lambda: ["cpu"],
        # for backend = "onnxruntime"; "auto" measures CUDA / TensorRT itself where onnxruntime has them
        metadata={"help": "onnxruntime providers in order: cpu, cuda, tensorrt, openvino (backend=onnxruntime)"},
    )
    intra_op_threads: Annotated[int, NON_NEGATIVE] = field(
        default=2, metadata={"help": "inference threads (0: the runtime's default, all cores)"}
    )
    # Inference runtime: onnxruntime (providers above) or openvino (pip install 'harvest-perception[openvino]'),
    # same pre/post-processing and masks. OpenVINO uses intra_op_threads as its thread count (0 = its own).
    # auto: measure every runtime and precision this machine has at start (<= backend_auto_budget_s) and keep the
    # fastest within the documented accuracy bound (harvest_perception/autoselect.py, docs/backends.md)
    backend: Annotated[str, OneOf(BACKENDS)] = field(
        default="auto", metadata={"help": "inference runtime: auto (measured at start), onnxruntime or openvino"}
    )
    backend_auto_budget_s: Annotated[float, Range(gt=0, le=60)] = 5.0
    openvino_device: str = "CPU"  # CPU | GPU | NPU (what the machine has)
    # f32 | bf16 | f16 | int8 (int8: the NAME.int8.onnx that `harvest export --int8` writes beside the model)
    openvino_precision: Annotated[str, OneOf(OPENVINO_PRECISIONS)] = "f32"
    conf: Annotated[float, UNIT] = field(default=0.25, metadata={"help": "score threshold"})
    iou: Annotated[float, UNIT] = field(default=0.7, metadata={"help": "NMS IoU threshold"})
    max_det: Annotated[int, Range(ge=1)] = field(default=300, metadata={"help": "most instances per image"})
    # keep only these class ids; empty = all
    classes: Annotated[list[int], NON_NEGATIVE] = field(default_factory=list)
    agnostic_nms: bool = False
    mask_threshold: Annotated[float, Range(gt=0, lt=1)] = 0.5  # on the mask probability (sigmoid of the logit)
    mask_codec: Annotated[str, OneOf(MASK_CODECS)] = "bitpack"  # bitpack | rle
    # Measured on the 2-core CPU (docs/perception.md, "Pipelined or not"): with inference on the CPU's cores the
    # overlap gains nothing and the thread hand-offs cost 5-15 %, so one frame at a time is the default; the
    # pipeline is for inference off the CPU (CUDA / TensorRT / an OpenVINO GPU or NPU), where it is the overlap.
    pipelined: bool = field(
        default=False,
        metadata={"help": "overlap decoding, inference and post-processing on three threads (for GPU/NPU inference)"},
    )
    # Input size. A dynamic-input model (harvest export --dynamic, the packaged ones) runs at any multiple of 32;
    # a fixed one only at its own size. input_size_from_depth picks it per frame (harvest_perception/input_size.py):
    # the largest size up to input_size at which a fruit at the frame's working depth stays at most
    # max_fruit_input_px wide (measured: docs/results.md, "Input size by fruit size").
    input_size: Annotated[int, Check(lambda v: v >= 0 and v % 32 == 0, "0 or a multiple of 32")] = field(
        default=0, metadata={"help": "letterbox size (a multiple of 32); 0: the model's own (metadata imgsz)"}
    )
    input_size_from_depth: bool = field(
        default=False,
        metadata={"help": "per frame, shrink the input so that the expected fruit stays <= max_fruit_input_px wide"},
    )
    max_fruit_input_px: Annotated[float, Range(gt=8)] = 80.0
    min_input_size: Annotated[int, Check(lambda v: v > 0 and v % 32 == 0, "a multiple of 32")] = 256
    fruit_diameter_m: Annotated[float, Range(ge=0.01, le=0.3)] = (
        0.075  # a typical orange; sets the expected fruit width with the depth and fx
    )
    expected_width: Annotated[int, NON_NEGATIVE] = (
        0  # frames of another size are dropped as wrong_size; 0 = accept any size
    )
    expected_height: Annotated[int, NON_NEGATIVE] = 0
    max_frame_pixels: Annotated[int, Range(ge=1)] = (
        4096 * 4096
    )  # larger frames are dropped as wrong_size (protects memory)
    # Bounded work per frame: a frame whose decoding (and input sizing) took longer than this is abandoned before
    # inference (over_budget); the stream goes on with the next.
    frame_budget_s: Annotated[float, Range(gt=0, le=60)] = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()  # every field's declared range or choices
        if self.camera_ids:
            from .cameras import CameraIdError, parse_cameras

            try:
                parse_cameras(self.camera_ids, self.robot_id)
            except CameraIdError as exc:
                raise ConfigError("camera_ids", str(exc)) from exc
        if self.camera_ids and (self.pipelined or self.input_size_from_depth):
            raise ConfigError("camera_ids", "many cameras run one frame at a time at one input size: set pipelined "
                              "and input_size_from_depth false")  # fmt: skip
        if self.model:  # a file or a packaged model id (not a range: what it names must exist)
            path = resolve_model_path(self.model)
            if not path.is_file():
                raise ConfigError("model", model_not_found(self.model))
        if (self.expected_width == 0) != (self.expected_height == 0):
            raise ConfigError("expected_width", "set both expected_width and expected_height, or neither")
        if self.input_size and self.min_input_size > self.input_size:
            raise ConfigError("min_input_size", f"{self.min_input_size} is above input_size {self.input_size}")
        if self.input_size_from_depth and self.pipelined:
            raise ConfigError("input_size_from_depth", "is for one frame at a time: set pipelined = false")

    @property
    def model_path(self) -> Path:
        return resolve_model_path(self.model)

    def segment_options(self) -> SegmentOptions:
        return SegmentOptions(
            conf=self.conf,
            iou=self.iou,
            max_det=self.max_det,
            classes=tuple(self.classes),
            agnostic_nms=self.agnostic_nms,
            mask_threshold=self.mask_threshold,
        )
