"""The evaluation's typed config (light: `harvest --help` builds its flags without the simulator or OpenCV)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

from harvest_core.config import NON_NEGATIVE, Range, check_fields

from .trial_config import INPUT_SIZE


@dataclass(frozen=True)
class EvalConfig:
    scenes: Annotated[int, Range(ge=1)] = 40
    first_seed: int = 1000
    model: str | None = None  # ONNX path for model masks; None: ground-truth masks only
    match_iou: Annotated[float, Range(gt=0, le=1)] = 0.5
    min_visible_px: Annotated[int, NON_NEGATIVE] = (
        0  # ground-truth fruits with fewer visible pixels still count (high occlusion)
    )
    min_amodal_px: Annotated[int, NON_NEGATIVE] = 200  # fruits smaller than this in the image are not evaluated
    # The model's input size: '' its own, N (a dynamic-input model), or 'depth': per frame from the depth image as
    # the perception service's input_size_from_depth picks it (its config defaults)
    input_size: Annotated[str, INPUT_SIZE] = ""

    def __post_init__(self) -> None:
        check_fields(self)  # frozen: checked here rather than through harvest_core.config.Checked
