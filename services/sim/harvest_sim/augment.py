"""The paper's augmentations of the occlusion-sensitive subsets (Section III-A), applied to an image and its
amodal/visible masks together: horizontal and vertical flips, rotation within +-15 deg, shear within
+-10 deg, exposure within +-15 %, and salt-and-pepper noise on up to 1.45 % of the pixels.

Geometric transforms use a black constant border (as Roboflow does) so that no unlabelled reflected fruit
appears; masks are warped with nearest-neighbour sampling and the polygons re-extracted from them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from harvest_core.rules import Range, check_fields


@dataclass(frozen=True)
class PaperAugmentation:
    flip_probability: Annotated[float, Range(ge=0.0, le=1.0)] = 0.5
    rotation_deg: Annotated[float, Range(ge=0.0, le=90.0)] = 15.0
    shear_deg: Annotated[float, Range(ge=0.0, le=45.0)] = 10.0
    exposure: Annotated[float, Range(ge=0.0, le=1.0)] = 0.15
    max_noise_fraction: Annotated[float, Range(ge=0.0, le=1.0)] = 0.0145

    def __post_init__(self) -> None:
        check_fields(self, "augment.")  # the declared ranges

    def sample_matrix(self, rng: np.random.Generator, width: int, height: int) -> np.ndarray:
        """2x3 affine about the image centre: flips, then shear, then rotation."""
        c = np.array([[1, 0, (width - 1) / 2], [0, 1, (height - 1) / 2], [0, 0, 1]], dtype=float)
        c_inv = np.linalg.inv(c)
        flip = np.diag(
            [
                -1.0 if rng.random() < self.flip_probability else 1.0,
                -1.0 if rng.random() < self.flip_probability else 1.0,
                1.0,
            ]
        )
        sx = math.tan(math.radians(rng.uniform(-self.shear_deg, self.shear_deg)))
        sy = math.tan(math.radians(rng.uniform(-self.shear_deg, self.shear_deg)))
        shear = np.array([[1, sx, 0], [sy, 1, 0], [0, 0, 1]], dtype=float)
        a = math.radians(rng.uniform(-self.rotation_deg, self.rotation_deg))
        rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        return (c @ rot @ shear @ flip @ c_inv)[:2]

    def apply(
        self, rng: np.random.Generator, rgb: np.ndarray, masks: list[np.ndarray]
    ) -> tuple[np.ndarray, list[np.ndarray]]:
        h, w = rgb.shape[:2]
        m = self.sample_matrix(rng, w, h)
        out = cv2.warpAffine(rgb, m, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        warped = [
            cv2.warpAffine(
                k.astype(np.uint8), m, (w, h), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT
            ).astype(bool)
            for k in masks
        ]
        gain = 1.0 + rng.uniform(-self.exposure, self.exposure)
        out = np.clip(out.astype(np.float32) * gain + 0.5, 0, 255).astype(np.uint8)
        n_noise = int(rng.uniform(0.0, self.max_noise_fraction) * h * w)
        if n_noise:
            idx = rng.choice(h * w, size=n_noise, replace=False)
            flat = out.reshape(-1, 3)
            flat[idx] = np.where(rng.random(n_noise) < 0.5, 0, 255)[:, None]
        return out, warped
