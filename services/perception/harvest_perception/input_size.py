"""Pick the model input size per frame from the fruit size the depth image predicts.

Pure (numpy only): the service calls it per frame, the tests with plain arrays.

Why: a model sees fruit best at the sizes it was trained on. The committed models trained 60 epochs at 320 and 7 at
480. Dataset v2's training fruit are 25 px wide at the 320 input (median; 62 px at the 95th percentile) and 38 px
(92 px) at 480. In the harvest camera's pre-grasp view the target fruit is 114-161 px wide in a 640x480 frame; at
the 480 input that is about 98 px, beyond most of the training, and the GDA model misses 4 of 41 heavily occluded
fruits. At 256-384 it misses 1 (lab/results-log.md, "Input size by fruit size"). Far views with small fruit still want
the full size. So each frame gets the largest input size, up to the default, at which the expected fruit stays at
most ``max_fruit_input_px`` wide.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["choose_input_size", "expected_fruit_width_px", "working_depth_m"]


def working_depth_m(depth_mm: np.ndarray, quantile: float = 0.25, step: int = 4) -> float | None:
    """The depth (m) of the frame's near surfaces: the ``quantile`` of its valid pixels (0 = no data).

    The fruit to pick are the near ones. In the harvest camera's view the lower quartile of the depth lies within
    0.02 m of the fruit (0.25-0.27 m over 12 scenes), where the median of the frame's centre falls behind them on
    the canopy (0.25-0.51 m) and would predict fruit up to half their true width. None without a valid pixel.
    Every ``step``-th row and column is read: a quartile needs no more, and the whole 640x480 frame cost 5 ms.
    """
    if depth_mm.ndim != 2 or depth_mm.size == 0:
        raise ValueError(f"depth must be an HxW array, got shape {depth_mm.shape}")
    if step < 1:
        raise ValueError(f"step must be >= 1, got {step}")
    if not 0 <= quantile <= 1:
        raise ValueError(f"quantile must be in [0, 1], got {quantile}")
    sample = depth_mm[::step, ::step]
    valid = sample[sample > 0]
    if valid.size == 0:
        return None
    return float(np.quantile(valid, quantile)) / 1000.0


def expected_fruit_width_px(depth_m: float | None, fx_px: float, fruit_diameter_m: float) -> float | None:
    """Pinhole width (px) of a fruit of ``fruit_diameter_m`` at ``depth_m``; None without a usable depth or fx."""
    if depth_m is None or not depth_m > 0 or not fx_px > 0:
        return None
    return fx_px * fruit_diameter_m / depth_m


def choose_input_size(
    fruit_px: float | None,
    frame_hw: tuple[int, int],
    max_size: int,
    min_size: int,
    max_fruit_input_px: float,
    stride: int = 32,
) -> int:
    """The largest multiple of ``stride`` in [min_size, max_size] that keeps ``fruit_px`` (source-frame pixels)
    at most ``max_fruit_input_px`` wide once the frame's long side is letterboxed to it.

    Without an expected fruit width (no depth), ``max_size``: the model's default.
    """
    if not 0 < min_size <= max_size:
        raise ValueError(f"need 0 < min_size <= max_size, got {min_size}, {max_size}")
    if fruit_px is None or not fruit_px > 0:
        return max_size
    long_side = max(frame_hw)
    size = math.floor(max_fruit_input_px * long_side / fruit_px / stride) * stride
    return int(min(max(size, min_size), max_size))


class InputSizer:
    """The per-frame rule with its settings (``PerceptionConfig`` fields), and a count of the sizes it chose."""

    def __init__(
        self,
        max_size: int,
        min_size: int,
        max_fruit_input_px: float,
        fruit_diameter_m: float,
        depth_quantile: float = 0.25,
    ) -> None:
        if not 0 < min_size <= max_size:
            raise ValueError(f"need 0 < min_size <= max_size, got {min_size}, {max_size}")
        self.max_size, self.min_size = max_size, min_size
        self.max_fruit_input_px, self.fruit_diameter_m = max_fruit_input_px, fruit_diameter_m
        self.depth_quantile = depth_quantile
        self.chosen: dict[int, int] = {}

    def __call__(self, depth_mm: np.ndarray, fx_px: float) -> int:
        depth_m = working_depth_m(depth_mm, self.depth_quantile)
        fruit_px = expected_fruit_width_px(depth_m, fx_px, self.fruit_diameter_m)
        size = choose_input_size(fruit_px, depth_mm.shape, self.max_size, self.min_size, self.max_fruit_input_px)
        self.chosen[size] = self.chosen.get(size, 0) + 1
        return size

    def summary(self) -> str:
        """``"384:120 480:3"``: frames per input size so far."""
        return " ".join(f"{s}:{n}" for s, n in sorted(self.chosen.items()))
