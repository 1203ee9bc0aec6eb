"""Asymmetric mask BCE of the paper, eq. (6), hooked into Ultralytics' segmentation loss."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from ultralytics.utils.loss import v8SegmentationLoss
from ultralytics.utils.ops import crop_mask

__all__ = ["AsymmetricSegmentationLoss", "MaskLossConfig", "asymmetric_bce_with_logits"]


@dataclass(frozen=True)
class MaskLossConfig:
    """Weights of eq. (6): ``alpha_fn`` on foreground pixels (y=1), ``alpha_fp`` on background (y=0)."""

    alpha_fn: float = 1.1
    alpha_fp: float = 0.9

    def __post_init__(self) -> None:
        for name in ("alpha_fn", "alpha_fp"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or value <= 0:
                raise ValueError(f"mask_loss.{name} must be a positive number, got {value!r}")

    @classmethod
    def from_yaml(cls, section: Any) -> MaskLossConfig | None:
        """Parse the model YAML's optional ``mask_loss`` section; ``None`` keeps Ultralytics' plain BCE."""
        if section is None:
            return None
        if not isinstance(section, dict):
            raise TypeError(f"mask_loss must be a mapping with alpha_fn / alpha_fp, got {section!r}")
        unknown = set(section) - {"alpha_fn", "alpha_fp"}
        if unknown:
            raise ValueError(f"mask_loss has unknown keys {sorted(unknown)}; expected alpha_fn, alpha_fp")
        return cls(**section)


def asymmetric_bce_with_logits(
    logits: torch.Tensor, target: torch.Tensor, alpha_fn: float = 1.1, alpha_fp: float = 0.9
) -> torch.Tensor:
    """Element-wise ``-[alpha_fn * y * log(p) + alpha_fp * (1 - y) * log(1 - p)]`` with ``p = sigmoid(logits)``.

    Computed with log-sigmoid so it stays finite for large logits, and exact for soft targets y in [0, 1].
    """
    return -(alpha_fn * target * F.logsigmoid(logits) + alpha_fp * (1.0 - target) * F.logsigmoid(-logits))


class AsymmetricSegmentationLoss(v8SegmentationLoss):
    """Ultralytics' YOLO segmentation loss with the mask BCE replaced by eq. (6); box and class terms unchanged."""

    def __init__(self, model: torch.nn.Module, mask_loss: MaskLossConfig | None = None, **kwargs: Any) -> None:
        super().__init__(model, **kwargs)
        self.mask_loss = mask_loss or MaskLossConfig()

    def single_mask_loss(  # type: ignore[override]  # an instance method on purpose: the base class calls it through self
        self, gt_mask: torch.Tensor, pred: torch.Tensor, proto: torch.Tensor, xyxy: torch.Tensor, area: torch.Tensor
    ) -> torch.Tensor:
        """Mask loss of one image, cropped to each instance box and normalised by box area, as upstream."""
        pred_mask = torch.einsum("in,nhw->ihw", pred, proto)
        loss = asymmetric_bce_with_logits(pred_mask, gt_mask, self.mask_loss.alpha_fn, self.mask_loss.alpha_fp)
        return (crop_mask(loss, xyxy).mean(dim=(1, 2)) / area).sum()
