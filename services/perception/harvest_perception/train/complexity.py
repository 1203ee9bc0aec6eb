"""Parameter and GFLOPs counts the way the paper reports them (fused model, GFLOPs at 640x640)."""

from __future__ import annotations

import copy
from dataclasses import asdict, dataclass

from torch import nn

__all__ = ["COUNTING", "Complexity", "model_complexity"]

COUNTING = "Ultralytics 8.4 fused model (Conv+BN folded), thop GFLOPs at 640x640"


@dataclass(frozen=True)
class Complexity:
    params: int
    gflops_640: float

    @property
    def params_m(self) -> float:
        return self.params / 1e6

    def to_dict(self) -> dict[str, float]:
        return {**asdict(self), "params_m": self.params_m, "counting": COUNTING}


def model_complexity(model: nn.Module, imgsz: int = 640) -> Complexity:
    """Count a fused deep copy of an Ultralytics model; the model itself is left untouched."""
    from ultralytics.utils.torch_utils import get_flops, get_num_params

    fused = copy.deepcopy(model).float().eval()
    fuse = getattr(fused, "fuse", None)  # Ultralytics models have it; nn.Module attributes type as Tensor | Module
    if fuse is not None:
        fused = fuse(verbose=False)
    return Complexity(params=get_num_params(fused), gflops_640=float(get_flops(fused, imgsz)))
