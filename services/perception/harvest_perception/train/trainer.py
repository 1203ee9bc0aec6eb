"""Offline training of our model YAMLs with Ultralytics' segmentation trainer."""

from __future__ import annotations

import json
import logging
import shlex
import sys
from collections.abc import Callable, Mapping
from dataclasses import asdict
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import torch
from ultralytics.models.yolo.segment import SegmentationTrainer
from ultralytics.utils import RANK

from harvest_core.errors import ConfigError
from harvest_perception.train.config import TrainConfig
from harvest_perception.train.dataset_hash import dataset_hash
from harvest_perception.train.model import GDASegmentationModel, load_model_config

__all__ = [
    "PORTABLE",
    "RUN_INFO",
    "GDASegmentationTrainer",
    "resume_training",
    "run_training",
    "write_portable_checkpoint",
]

LOG = logging.getLogger(__name__)
RUN_INFO = "harvest_run.json"  # written beside Ultralytics' args.yaml in the run directory
# weights/portable.pt: last.pt without optimizer and scaler state (~6 MB instead of ~20 MB), written after
# every epoch. Small enough to commit, so a training spread over several machines continues from it
# (EMA weights, epoch, best fitness, early-stopping state and args survive; SGD momentum restarts at zero).
PORTABLE = "portable.pt"


def write_portable_checkpoint(src: Path, dst: Path) -> Path:
    """Copy an Ultralytics checkpoint without its optimizer/scaler state (resumable, a third of the size)."""
    ckpt = torch.load(src, map_location="cpu", weights_only=False)
    ckpt["optimizer"] = None
    ckpt["scaler"] = None
    ckpt.pop("git", None)  # the machine's checkout, not the model's lineage
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_suffix(".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(dst)
    return dst


def _portable_callback(trainer) -> None:
    write_portable_checkpoint(Path(trainer.last), Path(trainer.wdir) / PORTABLE)


class GDASegmentationTrainer(SegmentationTrainer):
    """Ultralytics' SegmentationTrainer building :class:`GDASegmentationModel` from our YAMLs."""

    def get_model(self, cfg: dict | str | None = None, weights: torch.nn.Module | None = None, verbose: bool = True):
        if cfg is None:
            raise ValueError("GDASegmentationTrainer.get_model: a model YAML (or its dict) is needed")
        model = self.set_model_names_for_load(
            GDASegmentationModel(
                load_model_config(cfg), nc=self.data["nc"], ch=self.data["channels"], verbose=verbose and RANK == -1
            )
        )
        if weights:
            model.load(weights)
        return model


def _set_threads(threads: int | None) -> None:
    # Ultralytics' select_device() resets torch's thread count to its NUM_THREADS (cpu_count - 1).
    if threads is None:
        return
    from ultralytics.utils import torch_utils

    torch_utils.NUM_THREADS = threads
    torch.set_num_threads(threads)


def _overrides(cfg: TrainConfig) -> dict[str, Any]:
    model_yaml = load_model_config(cfg.model)["yaml_file"]
    return {
        "model": str(model_yaml),
        "data": str(cfg.data),
        "epochs": cfg.epochs,
        "imgsz": cfg.imgsz,
        "batch": cfg.batch,
        "optimizer": cfg.optimizer,
        "lr0": cfg.lr0,
        "lrf": cfg.lrf,
        "warmup_epochs": cfg.warmup_epochs,
        "momentum": cfg.momentum,
        "weight_decay": cfg.weight_decay,
        "amp": False,
        "seed": cfg.seed,
        "deterministic": True,
        "workers": cfg.workers,
        "device": cfg.device,
        "close_mosaic": cfg.close_mosaic,
        "patience": cfg.patience,
        "save_period": cfg.save_period,
        "project": str(cfg.project.resolve()),
        "name": cfg.model_id,
        "exist_ok": cfg.exist_ok,
        "plots": cfg.plots,
        "fraction": cfg.fraction,
        "cache": "ram" if cfg.cache else False,
        "freeze": cfg.freeze or None,
        "val": True,
        # Fine-tuning: the architecture comes from the YAML, matching weights from this checkpoint.
        "pretrained": str(cfg.weights) if cfg.weights is not None else False,
    }


def run_training(cfg: TrainConfig, callbacks: Mapping[str, Callable[[Any], None]] | None = None) -> Path:
    """Train from scratch; return the run directory (weights/best.pt, weights/last.pt, results.csv, plots).

    ``callbacks`` maps Ultralytics trainer events (``on_fit_epoch_end`` ...) to extra callbacks.
    """
    from harvest_perception.train.datasets import prepare_data

    cfg.data = prepare_data(cfg.data, cfg.project.parent / "data")  # a yaml as is; COCO exports converted once
    if not cfg.data.is_file():
        raise ConfigError("data", f"{cfg.data} does not exist")
    _set_threads(cfg.threads)
    data_hash = dataset_hash(cfg.data)
    if cfg.weights is not None and not cfg.weights.is_file():
        raise FileNotFoundError(f"TrainConfig.weights: {cfg.weights} does not exist")
    trainer = GDASegmentationTrainer(overrides=_overrides(cfg))
    trainer.add_callback("on_model_save", _portable_callback)
    for event, callback in (callbacks or {}).items():
        trainer.add_callback(event, callback)
    save_dir = Path(trainer.save_dir)
    save_dir.mkdir(parents=True, exist_ok=True)
    info = {
        "model_id": cfg.model_id,
        "config": {k: str(v) if isinstance(v, Path) else v for k, v in asdict(cfg).items()},
        "model_yaml": str(load_model_config(cfg.model)["yaml_file"]),
        "data_hash": data_hash,
        "init_weights": str(cfg.weights) if cfg.weights is not None else None,
        "command": shlex.join(["harvest", *sys.argv[1:]]) if sys.argv[1:2] == ["train"] else shlex.join(sys.argv),
        "started_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "torch": torch.__version__,
    }
    (save_dir / RUN_INFO).write_text(json.dumps(info, indent=2))
    LOG.info("training %s into %s (data %s)", cfg.model_id, save_dir, data_hash)
    trainer.train()
    return save_dir


def resume_training(
    run: Path,
    workers: int | None = None,
    threads: int | None = None,
    data: Path | None = None,
    save_dir: Path | None = None,
) -> Path:
    """Resume an interrupted run from its ``weights/last.pt``, or from any checkpoint, e.g. a committed
    ``portable.pt`` on another machine (then ``data`` and ``save_dir`` say where things are here)."""
    run = Path(run)
    last = run if run.suffix == ".pt" else run / "weights" / "last.pt"
    if not last.is_file() and run.suffix != ".pt" and (run / "weights" / PORTABLE).is_file():
        last = run / "weights" / PORTABLE
    if not last.is_file():
        raise FileNotFoundError(f"no checkpoint to resume at {last}")
    _set_threads(threads)
    overrides: dict[str, Any] = {"resume": str(last), "model": str(last)}
    if workers is not None:
        overrides["workers"] = workers
    if data is not None:
        if not Path(data).is_file():
            raise FileNotFoundError(f"resume data: {data} does not exist")
        overrides["data"] = str(data)
    if save_dir is not None:
        overrides["save_dir"] = str(Path(save_dir).resolve())
    trainer = GDASegmentationTrainer(overrides=overrides)
    trainer.add_callback("on_model_save", _portable_callback)
    info_path = Path(trainer.save_dir) / RUN_INFO
    if info_path.is_file():
        info = json.loads(info_path.read_text())
        info.setdefault("resumed", []).append(shlex.join(["harvest", *sys.argv[1:]]))
        info_path.write_text(json.dumps(info, indent=2))
    LOG.info("resuming %s", last)
    trainer.train()
    return Path(trainer.save_dir)
