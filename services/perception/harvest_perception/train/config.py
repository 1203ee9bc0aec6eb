"""Typed, validated configurations of the train / export / eval commands."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from harvest_core.config import FRACTION, NON_NEGATIVE, POSITIVE, Check, Checked, Range
from harvest_core.errors import ConfigError

__all__ = ["EvalConfig", "ExportConfig", "TrainConfig"]


def _h(default: object, text: str) -> Any:
    """A field with its CLI help (``harvest_core.config.add_config_arguments`` generates the flags)."""
    return field(default=default, metadata={"help": text})


def _multiple_of_32(value: object) -> bool:
    return value is None or (isinstance(value, int) and not isinstance(value, bool) and value >= 32 and not value % 32)


IMGSZ = Check(_multiple_of_32, "a positive multiple of 32")


@dataclass
class TrainConfig(Checked):
    """Training run; defaults are the paper's (Sec. III-B): from scratch, SGD, lr0 0.01, momentum 0.937,
    weight decay 5e-4, batch 8, 100 epochs. Loss gains, schedule and augmentation stay Ultralytics' defaults."""

    model: str = "gda-yolo11n-seg.yaml"
    data: Path = _h(Path("data/citrus-amodal-v2/data.yaml"), "Ultralytics data.yaml (with --resume: the checkpoint's)")
    model_id: Annotated[str, Check(lambda m: bool(m) and "/" not in m, "a plain name")] = _h(
        "gda-yolo11n", "run name and exported model id (default: from --model)"
    )
    epochs: Annotated[int, POSITIVE] = 100
    imgsz: Annotated[int, IMGSZ] = _h(640, "square training size, a multiple of 32")
    batch: Annotated[int, POSITIVE] = 8
    optimizer: str = "SGD"
    lr0: Annotated[float, POSITIVE] = _h(0.01, "initial learning rate")
    lrf: Annotated[float, FRACTION] = _h(
        0.01, "final learning rate as a fraction of lr0 (linear decay over the epochs)"
    )
    warmup_epochs: Annotated[float, NON_NEGATIVE] = _h(
        3.0, "epochs of learning-rate warm-up (0 when continuing a trained model: no bias-lr spike)"
    )
    momentum: Annotated[float, Range(ge=0, lt=1)] = 0.937
    weight_decay: Annotated[float, NON_NEGATIVE] = 5e-4
    seed: int = 0
    workers: Annotated[int, NON_NEGATIVE] = _h(0, "dataloader workers")
    threads: Annotated[int | None, Range(ge=1)] = _h(None, "torch CPU threads (none: Ultralytics' choice)")
    device: str = _h("cpu", "torch device: cpu, 0 (first CUDA GPU), 0,1 ...")
    close_mosaic: int = _h(10, "last epochs without mosaic augmentation")
    patience: Annotated[int, POSITIVE] = _h(100, "early-stopping patience in epochs")
    save_period: int = _h(-1, "also keep a checkpoint every N epochs (-1: never)")
    project: Path = _h(Path("runs/train"), "runs go to PROJECT/MODEL_ID")
    exist_ok: bool = _h(False, "reuse PROJECT/MODEL_ID instead of a numbered new directory")
    plots: bool = _h(True, "write Ultralytics' training plots")
    fraction: Annotated[float, FRACTION] = _h(1.0, "fraction of the training set to use")
    cache: bool = _h(False, "keep decoded, resized training images in RAM")
    freeze: Annotated[int, NON_NEGATIVE] = _h(
        0,
        "train only the layers from this index of the model YAML on (0: all; 11: neck and head; 24: GDA's "
        "Segment head alone, 23: B's); frozen BatchNorm keeps its statistics",
    )
    weights: Annotated[Path | None, Check(lambda w: w is None or w.suffix == ".pt", "a .pt checkpoint")] = _h(
        None,
        "start from this checkpoint's weights instead of from scratch (fine-tuning on your own photos: a "
        "committed models/*.pt); the schedule starts anew",
    )

    def __post_init__(self) -> None:
        self.data = Path(self.data)
        if self.weights is not None:
            self.weights = Path(self.weights)
        self.project = Path(self.project)
        super().__post_init__()  # every field's declared range or choices

    @property
    def run_dir(self) -> Path:
        return self.project / self.model_id


@dataclass
class ExportConfig(Checked):
    """ONNX export of a trained checkpoint with the metadata the perception service reads, and optionally its INT8
    model. ``weights`` may also be an exported ``.onnx``: then only the INT8 model is written (``int8`` true)."""

    weights: Annotated[Path, Check(lambda w: w.suffix in (".pt", ".onnx"), "a .pt checkpoint or an exported .onnx")]
    output: Path | None = _h(None, "destination .onnx (required for a .pt; an .onnx is its own)")
    model_id: str = _h("", "model id written into the metadata (required for a .pt; an .onnx keeps its own)")
    imgsz: Annotated[int | None, IMGSZ] = _h(None, "input size (none: the size it was trained at)")
    opset: Annotated[int, Range(ge=11, le=21)] = 17  # what onnxruntime 1.31 runs
    simplify: bool = _h(True, "simplify the graph with onnxslim")
    dynamic: bool = _h(
        False, "dynamic input height and width (imgsz stays the default): the service may pick its input size"
    )
    data: Path | None = _h(None, "data.yaml whose hash goes into the metadata (none: the training run's)")
    int8: bool = _h(False, "also write NAME.int8.onnx beside NAME.onnx: static INT8 quantisation, QDQ, calibrated")
    calibration_images: int = _h(64, "with --int8: how many images calibrate the activation ranges")
    calibration_data: Path = _h(
        Path("data/citrus-amodal-v2/images/train"), "with --int8: folder of calibration images (.jpg/.png)"
    )

    def __post_init__(self) -> None:
        self.weights = Path(self.weights)
        self.calibration_data = Path(self.calibration_data)
        super().__post_init__()  # every field's declared range or choices
        if self.weights.suffix == ".onnx":
            if not self.int8:
                raise ConfigError("int8", f"an .onnx ({self.weights}) is already exported: add --int8 to quantise it")
            if self.output is not None and Path(self.output) != self.weights:
                raise ConfigError("output", "an .onnx is quantised beside itself: leave --output out")
            self.output = self.weights
        if self.output is None:
            raise ConfigError("output", "a .pt needs a destination .onnx")
        self.output = Path(self.output)
        if self.output.suffix != ".onnx":
            raise ConfigError("output", f"must end in .onnx, got {self.output}")
        if not self.model_id and self.weights.suffix == ".pt":
            raise ConfigError("model_id", "must not be empty")
        if self.int8:
            POSITIVE("calibration_images", self.calibration_images)  # needed with --int8 only
            if not self.calibration_data.is_dir():
                raise ConfigError("calibration_data", f"{self.calibration_data} is not a folder of images")


@dataclass
class EvalConfig(Checked):
    """Evaluation of one or more models on a test set and on each occlusion subset."""

    models: Annotated[dict[str, Path], Check(bool, "at least one model")]
    data: Path = field(metadata={"help": "data.yaml of the test set"})
    subsets: dict[str, Path] = field(default_factory=dict)
    split: str = _h("test", "split of --data (subsets: this split if defined, else test/val)")
    imgsz: Annotated[int | None, IMGSZ] = _h(None, "input size (none: the size each model was trained/exported at)")
    batch: Annotated[int, POSITIVE] = _h(8, "batch for .pt models (.onnx runs at batch 1)")
    conf: Annotated[float, Range(ge=0, lt=1)] = _h(
        0.001, "confidence threshold of the validator (mAP needs the whole PR curve: keep it low)"
    )
    iou: Annotated[float, Range(gt=0, le=1)] = _h(0.7, "NMS IoU threshold")
    output: Path = _h(Path("runs/eval"), "output folder")
    workers: int = _h(0, "dataloader workers")

    def __post_init__(self) -> None:
        super().__post_init__()  # every field's declared range or choices
        self.models = {k: Path(v) for k, v in self.models.items()}
        self.data, self.output = Path(self.data), Path(self.output)
        self.subsets = {k: Path(v) for k, v in self.subsets.items()}
        for name, path in {**self.models, "data": self.data, **self.subsets}.items():
            if not path.exists():
                raise ConfigError(name, f"path {path} does not exist")
