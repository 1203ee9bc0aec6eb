"""GDA-YOLO11 segmentation model: Ultralytics' SegmentationModel with the asymmetric mask loss when configured.

Checkpoints pickle this class by its import path ``harvest_perception.train.model.GDASegmentationModel``, so
anything that reloads them (Ultralytics' validator, exporter, ``YOLO(path)``) needs this package installed.
"""

from __future__ import annotations

import copy
from importlib import resources
from pathlib import Path
from typing import Any

import yaml
from ultralytics.nn.tasks import SegmentationModel

from harvest_perception.train.loss import AsymmetricSegmentationLoss, MaskLossConfig
from harvest_perception.train.registry import register_modules

register_modules()

__all__ = ["GDASegmentationModel", "load_model_config", "model_config_path"]


def model_config_path(name: str | Path) -> Path:
    """Resolve a model YAML: an existing path, or a file name / stem shipped in ``harvest_perception.train.cfg``."""
    path = Path(name)
    if path.is_file():
        return path
    stem = path.name if path.suffix in {".yaml", ".yml"} else f"{path.name}.yaml"
    shipped = Path(str(resources.files("harvest_perception.train") / "cfg" / stem))
    if shipped.is_file():
        return shipped
    raise FileNotFoundError(f"model config {name!s} is neither a file nor one of the shipped configs")


def load_model_config(cfg: dict[str, Any] | str | Path) -> dict[str, Any]:
    """Load a model YAML into the dict Ultralytics' ``parse_model`` takes, with an explicit ``scale``.

    We parse the YAML ourselves so Ultralytics' file-name heuristics (scale guessed from the file stem) never
    apply to our configs.
    """
    if isinstance(cfg, dict):
        d = copy.deepcopy(cfg)
    else:
        path = model_config_path(cfg)
        d = yaml.safe_load(path.read_text())
        if not isinstance(d, dict):
            raise TypeError(f"{path}: a model YAML must be a mapping")
        d.setdefault("yaml_file", str(path))
    for key in ("backbone", "head", "nc"):
        if key not in d:
            raise ValueError(f"model config {d.get('yaml_file', '<dict>')} lacks the required key {key!r}")
    scales = d.get("scales") or {}
    if not d.get("scale"):
        if len(scales) != 1:
            raise ValueError("model config must set 'scale' when it defines more than one scale")
        d["scale"] = next(iter(scales))
    MaskLossConfig.from_yaml(d.get("mask_loss"))  # fail at load time, naming the field
    return d


class GDASegmentationModel(SegmentationModel):
    """YOLO11-seg built from our YAMLs; a ``mask_loss`` YAML section selects the asymmetric mask BCE."""

    yaml: dict[str, Any]  # the model config Ultralytics keeps (nn.Module attributes type as Tensor | Module)

    def __init__(
        self,
        cfg: dict[str, Any] | str | Path = "gda-yolo11n-seg.yaml",
        ch: int = 3,
        nc: int | None = None,
        verbose: bool = True,
    ) -> None:
        super().__init__(cfg=load_model_config(cfg), ch=ch, nc=nc, verbose=verbose)

    @property
    def mask_loss_config(self) -> MaskLossConfig | None:
        return MaskLossConfig.from_yaml(self.yaml.get("mask_loss"))

    def init_criterion(self):
        """Asymmetric mask BCE (eq. 6) when the YAML asks for it, else Ultralytics' loss unchanged."""
        mask_loss = self.mask_loss_config
        if mask_loss is None:
            return super().init_criterion()
        return AsymmetricSegmentationLoss(self, mask_loss=mask_loss)
