"""Typed, validated configurations of the train / export / eval commands."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["EvalConfig", "ExportConfig", "TrainConfig"]


def _positive(obj: object, *names: str) -> None:
    for name in names:
        value = getattr(obj, name)
        if not isinstance(value, (int, float)) or isinstance(value, bool) or value <= 0:
            raise ValueError(f"{type(obj).__name__}.{name} must be > 0, got {value!r}")


def _imgsz(obj: object) -> None:
    value = obj.imgsz  # type: ignore[attr-defined]
    if not isinstance(value, int) or value < 32 or value % 32:
        raise ValueError(f"{type(obj).__name__}.imgsz must be a positive multiple of 32, got {value!r}")


@dataclass
class TrainConfig:
    """Training run; defaults are the paper's (Sec. III-B): from scratch, SGD, lr0 0.01, momentum 0.937,
    weight decay 5e-4, batch 8, 100 epochs. Loss gains, schedule and augmentation stay Ultralytics' defaults."""

    model: str = "gda-yolo11n-seg.yaml"
    data: Path = Path("data/citrus-amodal-v2/data.yaml")
    model_id: str = "gda-yolo11n"
    epochs: int = 100
    imgsz: int = 640
    batch: int = 8
    optimizer: str = "SGD"
    lr0: float = 0.01
    momentum: float = 0.937
    weight_decay: float = 5e-4
    seed: int = 0
    workers: int = 0
    threads: int | None = None
    device: str = "cpu"
    close_mosaic: int = 10
    patience: int = 100
    save_period: int = -1
    project: Path = Path("runs/train")
    exist_ok: bool = False
    plots: bool = True
    fraction: float = 1.0
    cache: bool = False  # keep decoded, resized training images in RAM
    weights: Path | None = None  # start from this checkpoint's weights (fine-tuning); None: from scratch

    def __post_init__(self) -> None:
        self.data = Path(self.data)
        if self.weights is not None:
            self.weights = Path(self.weights)
            if self.weights.suffix != ".pt":
                raise ValueError(f"TrainConfig.weights must be a .pt checkpoint, got {self.weights}")
        self.project = Path(self.project)
        _positive(self, "epochs", "batch", "lr0", "patience", "fraction")
        _imgsz(self)
        if not 0 <= self.momentum < 1:
            raise ValueError(f"TrainConfig.momentum must be in [0, 1), got {self.momentum!r}")
        if self.weight_decay < 0:
            raise ValueError(f"TrainConfig.weight_decay must be >= 0, got {self.weight_decay!r}")
        if self.workers < 0:
            raise ValueError(f"TrainConfig.workers must be >= 0, got {self.workers!r}")
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"TrainConfig.threads must be >= 1, got {self.threads!r}")
        if self.fraction > 1:
            raise ValueError(f"TrainConfig.fraction must be in (0, 1], got {self.fraction!r}")
        if not self.model_id or "/" in self.model_id:
            raise ValueError(f"TrainConfig.model_id must be a plain name, got {self.model_id!r}")

    @property
    def run_dir(self) -> Path:
        return self.project / self.model_id


@dataclass
class ExportConfig:
    """ONNX export of a trained checkpoint with the metadata the perception service reads."""

    weights: Path
    output: Path
    model_id: str
    imgsz: int | None = None  # None: the size it was trained at
    opset: int = 17
    simplify: bool = True
    data: Path | None = None  # dataset whose hash goes into the metadata; None: the one it was trained on

    def __post_init__(self) -> None:
        self.weights, self.output = Path(self.weights), Path(self.output)
        if self.weights.suffix != ".pt":
            raise ValueError(f"ExportConfig.weights must be a .pt checkpoint, got {self.weights}")
        if self.output.suffix != ".onnx":
            raise ValueError(f"ExportConfig.output must end in .onnx, got {self.output}")
        if self.imgsz is not None:
            _imgsz(self)
        if not 11 <= self.opset <= 21:
            raise ValueError(f"ExportConfig.opset must be in [11, 21] (onnxruntime 1.31 runs these), got {self.opset}")
        if not self.model_id:
            raise ValueError("ExportConfig.model_id must not be empty")


@dataclass
class EvalConfig:
    """Evaluation of one or more models on a test set and on each occlusion subset."""

    models: dict[str, Path]
    data: Path
    subsets: dict[str, Path] = field(default_factory=dict)
    split: str = "test"
    imgsz: int | None = None
    batch: int = 8
    conf: float = 0.001
    iou: float = 0.7
    output: Path = Path("runs/eval")
    workers: int = 0

    def __post_init__(self) -> None:
        if not self.models:
            raise ValueError("EvalConfig.models must name at least one model")
        self.models = {k: Path(v) for k, v in self.models.items()}
        self.data, self.output = Path(self.data), Path(self.output)
        self.subsets = {k: Path(v) for k, v in self.subsets.items()}
        for name, path in {**self.models, "data": self.data, **self.subsets}.items():
            if not path.exists():
                raise FileNotFoundError(f"EvalConfig: {name} path {path} does not exist")
        if self.imgsz is not None:
            _imgsz(self)
        _positive(self, "batch")
        if not 0 <= self.conf < 1 or not 0 < self.iou <= 1:
            raise ValueError(f"EvalConfig.conf must be in [0, 1) and iou in (0, 1], got {self.conf}, {self.iou}")
