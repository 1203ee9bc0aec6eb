"""The evaluation's typed config (light: `harvest --help` builds its flags without the simulator or OpenCV)."""

from __future__ import annotations

from dataclasses import dataclass

from harvest_core.errors import ConfigError

from .trial_config import check_input_size


@dataclass(frozen=True)
class EvalConfig:
    scenes: int = 40
    first_seed: int = 1000
    model: str | None = None  # ONNX path for model masks; None: ground-truth masks only
    match_iou: float = 0.5
    min_visible_px: int = 0  # ground-truth fruits with fewer visible pixels still count (high occlusion)
    min_amodal_px: int = 200  # fruits smaller than this in the image are not evaluated
    # The model's input size: '' its own, N (a dynamic-input model), or 'depth': per frame from the depth image as
    # the perception service's input_size_from_depth picks it (its config defaults)
    input_size: str = ""

    def __post_init__(self) -> None:
        if self.scenes < 1:
            raise ConfigError("scenes", f"{self.scenes} must be >= 1")
        if not 0.0 < self.match_iou <= 1.0:
            raise ConfigError("match_iou", f"{self.match_iou} must be in (0, 1]")
        check_input_size(self.input_size)
        for name in ("min_visible_px", "min_amodal_px"):
            if getattr(self, name) < 0:
                raise ConfigError(name, f"{getattr(self, name)} must be >= 0")
