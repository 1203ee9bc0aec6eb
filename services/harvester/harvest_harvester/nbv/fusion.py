"""Fusion of one fruit's estimates from several views into the one the arm picks.

Pure (numpy). Each view that saw the fruit gives the localiser's sphere (centre, radius in the base frame),
its occlusion estimate and quality. A view's weight is its quality (score x depth support x sqrt(1 -
occlusion)) times sqrt(1 - occlusion) again: a view that sees more of the fruit fits its sphere to more of its
surface, and the localiser's errors grow with occlusion (docs/localiser.md). The views that agree (centres
within ``agree_m`` of the anchor: the view whose neighbourhood carries the most weight) are averaged, weighted;
the others (a false detection, a leaf fitted as fruit) are left out. The source view is the heaviest one used:
its target's identity (instance, picking pixel, frame) is the one the pick is recorded against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ViewEstimate:
    view: int  # 0 = the first view
    centre_m: np.ndarray  # base frame
    radius_m: float
    occlusion: float | None  # the localiser's estimate, 0..1; None unknown
    quality: float  # the localiser's, 0..1
    score: float = 1.0

    @property
    def weight(self) -> float:
        occ = 0.5 if self.occlusion is None or not 0.0 <= self.occlusion <= 1.0 else self.occlusion
        return max(float(self.quality), 1e-6) * math.sqrt(max(1.0 - occ, 1e-6))


@dataclass(frozen=True)
class FusedEstimate:
    centre_m: np.ndarray
    radius_m: float
    source_view: int  # the heaviest view used
    views_used: tuple[int, ...]
    views_left_out: tuple[int, ...]
    spread_m: float  # weighted RMS distance of the used views' centres from the fused one


def fuse(estimates: Sequence[ViewEstimate], agree_m: float = 0.025) -> FusedEstimate:
    """One estimate from the views' (see the module docstring). Raises ValueError when there is none."""
    if not estimates:
        raise ValueError("no view estimates to fuse")
    centres = np.array([e.centre_m for e in estimates], dtype=float)
    weights = np.array([e.weight for e in estimates])
    near = np.linalg.norm(centres[:, None, :] - centres[None, :, :], axis=2) <= agree_m
    support = near @ weights
    # the anchor: most supporting weight, then its own weight (a lone heavy view beats a lone light one)
    anchor = max(range(len(estimates)), key=lambda i: (round(float(support[i]), 9), weights[i]))
    used = near[anchor]
    w = weights[used]
    centre = (centres[used] * w[:, None]).sum(axis=0) / w.sum()
    radius = float(np.dot([e.radius_m for e, u in zip(estimates, used, strict=True) if u], w) / w.sum())
    spread = float(math.sqrt(np.dot(w, np.sum((centres[used] - centre) ** 2, axis=1)) / w.sum()))
    idx = np.nonzero(used)[0]
    source = estimates[int(idx[np.argmax(w)])].view
    return FusedEstimate(
        centre,
        radius,
        source,
        tuple(estimates[int(i)].view for i in idx),
        tuple(e.view for e, u in zip(estimates, used, strict=True) if not u),
        spread,
    )
