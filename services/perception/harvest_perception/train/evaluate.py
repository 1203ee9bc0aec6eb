"""Evaluation of amodal masks and boxes: P, R, mAP@50, mAP@50:95, inference time, params, GFLOPs.

Metrics are Ultralytics' validator (the tool the paper used), run on the ``.pt`` checkpoint or the exported
``.onnx`` (onnxruntime on CPU). PR-curve plots land in each run's directory.
"""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from pathlib import Path

import yaml

from harvest_perception.train.config import EvalConfig

__all__ = ["DetMetrics", "EvalResult", "evaluate_all", "evaluate_one", "model_size", "native_imgsz", "resolve_split"]

LOG = logging.getLogger(__name__)


@dataclass(frozen=True)
class DetMetrics:
    precision: float
    recall: float
    map50: float
    map50_95: float


@dataclass(frozen=True)
class EvalResult:
    model: str
    dataset: str
    split: str
    images: int
    instances: int
    mask: DetMetrics
    box: DetMetrics
    inference_ms: float
    total_ms: float
    params: int | None
    gflops_640: float | None
    plots_dir: str
    mask_pr_curve: list[float]  # precision at recall 0, 0.01, ..., 1 (IoU 0.5, mean over classes)

    def to_dict(self) -> dict:
        return asdict(self)


def model_size(path: Path) -> tuple[int | None, float | None]:
    """Fused params and GFLOPs@640: counted from a .pt, or read from our ONNX metadata."""
    if path.suffix == ".onnx":
        from harvest_perception.train.export import read_onnx_metadata

        meta = read_onnx_metadata(path)
        params, gflops = meta.get("params"), meta.get("gflops")
        return (int(params) if params else None, float(gflops) if gflops else None)
    import torch
    from ultralytics import YOLO

    from harvest_perception.train.complexity import model_complexity

    model = YOLO(str(path), task="segment").model
    assert isinstance(model, torch.nn.Module), type(model)  # loaded from a .pt (Ultralytics annotates a str too)
    c = model_complexity(model)
    return c.params, c.gflops_640


def resolve_split(data_yaml: Path, preferred: str) -> str:
    """``preferred`` when the data.yaml defines it, else its ``test`` or ``val`` split."""
    spec = yaml.safe_load(Path(data_yaml).read_text()) or {}
    for split in (preferred, "test", "val"):
        if spec.get(split):
            return split
    raise ValueError(f"{data_yaml} defines none of the splits {preferred!r}, 'test', 'val'")


def native_imgsz(path: Path, yolo) -> int:
    """The input size a model was trained (.pt) or exported (.onnx) at."""
    if path.suffix == ".onnx":
        from harvest_perception.train.export import read_onnx_metadata

        return int(json.loads(read_onnx_metadata(path)["imgsz"])[0])
    return int((getattr(yolo.model, "args", None) or {}).get("imgsz", 640))


def count_images(data_yaml: Path, split: str) -> int:
    """Number of images in a split of a data.yaml (directories or .txt image lists)."""
    from ultralytics.data.utils import IMG_FORMATS, check_det_dataset

    sources = check_det_dataset(str(data_yaml))[split]
    total = 0
    for source in sources if isinstance(sources, list) else [sources]:
        source = Path(source)
        if source.is_dir():
            total += sum(1 for p in source.rglob("*") if p.suffix.lower().lstrip(".") in IMG_FORMATS)
        elif source.suffix == ".txt":
            total += sum(1 for line in source.read_text().splitlines() if line.strip())
    return total


PR_POINTS = 101


def _pr_curve(metric) -> list[float]:
    """Ultralytics' interpolated PR curve (IoU 0.5) resampled on a 101-point recall grid."""
    import numpy as np

    px, prec = np.asarray(metric.px), np.asarray(metric.prec_values)
    if prec.size == 0:
        return [0.0] * PR_POINTS
    grid = np.linspace(0.0, 1.0, PR_POINTS)
    return [round(float(v), 5) for v in np.interp(grid, px, prec.mean(axis=0))]


def _metrics(m) -> DetMetrics:
    return DetMetrics(float(m.mp), float(m.mr), float(m.map50), float(m.map))


def evaluate_one(
    cfg: EvalConfig, name: str, model_path: Path, dataset: str, data_yaml: Path, size: tuple[int | None, float | None]
) -> EvalResult:
    from ultralytics import YOLO

    split = resolve_split(data_yaml, cfg.split)
    yolo = YOLO(str(model_path), task="segment")
    imgsz = cfg.imgsz or native_imgsz(model_path, yolo)
    metrics = yolo.val(
        data=str(data_yaml),
        split=split,
        batch=1 if model_path.suffix == ".onnx" else cfg.batch,
        conf=cfg.conf,
        iou=cfg.iou,
        device="cpu",
        workers=cfg.workers,
        plots=True,
        project=str(cfg.output.resolve()),
        name=f"{name}-{dataset}",
        exist_ok=True,
        verbose=False,
        imgsz=imgsz,
    )
    speed = metrics.speed
    nt = getattr(metrics, "nt_per_class", None)
    return EvalResult(
        model=name,
        dataset=dataset,
        split=split,
        images=count_images(data_yaml, split),
        instances=int(nt.sum()) if nt is not None else 0,
        mask=_metrics(metrics.seg),
        box=_metrics(metrics.box),
        inference_ms=float(speed["inference"]),
        total_ms=float(speed["preprocess"] + speed["inference"] + speed["postprocess"]),
        params=size[0],
        gflops_640=size[1],
        plots_dir=str(metrics.save_dir),
        mask_pr_curve=_pr_curve(metrics.seg),
    )


def evaluate_all(cfg: EvalConfig) -> list[EvalResult]:
    """Every model on the test set and on every subset, in that order."""
    datasets = {"test": cfg.data, **cfg.subsets}
    results = []
    for name, path in cfg.models.items():
        size = model_size(path)
        for dataset, data_yaml in datasets.items():
            LOG.info("evaluating %s on %s (%s)", name, dataset, data_yaml)
            results.append(evaluate_one(cfg, name, path, dataset, data_yaml, size))
    return results
