"""Analytic RGB-D scenes for unit tests: a spherical fruit, an optional flat leaf in front, a back wall."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from harvest_core.camera import PinholeCamera
from harvest_localiser.depth import MaskCrop

CAM = PinholeCamera(640, 480, 502.6, 502.6, 319.5, 239.5)


@dataclass
class Scene:
    depth_mm: np.ndarray
    amodal: np.ndarray  # bool HxW, the whole fruit
    visible: np.ndarray  # bool HxW, fruit pixels not hidden by the leaf
    centre: np.ndarray  # optical frame, m
    radius: float

    def crop(self) -> MaskCrop:
        rows, cols = np.nonzero(self.amodal)
        y0, x0 = rows.min(), cols.min()
        c = self.amodal[y0 : rows.max() + 1, x0 : cols.max() + 1]
        return MaskCrop(c, int(x0), int(y0), self.amodal.shape[1], self.amodal.shape[0])

    @property
    def front(self) -> np.ndarray:
        return self.centre - self.radius * self.centre / np.linalg.norm(self.centre)


def sphere_scene(
    centre=(0.02, -0.01, 0.45),
    radius: float = 0.038,
    leaf_z: float | None = None,
    leaf_cover_u: float | None = None,
    wall_z: float = 1.6,
    noise_mm: float = 0.0,
    holes: float = 0.0,
    cam: PinholeCamera = CAM,
    seed: int = 0,
) -> Scene:
    """Depth of a sphere before a wall; a leaf at ``leaf_z`` hides the image columns u < ``leaf_cover_u``."""
    rng = np.random.default_rng(seed)
    c = np.asarray(centre, dtype=float)
    v, u = np.mgrid[0 : cam.height, 0 : cam.width].astype(float)
    d = cam.rays(np.stack([u, v], axis=-1))
    dc = d @ c
    disc = dc**2 - (c @ c - radius**2)
    amodal = disc >= 0
    t = np.where(amodal, dc - np.sqrt(np.clip(disc, 0, None)), np.inf)
    z = np.where(amodal, t * d[..., 2], wall_z)
    visible = amodal.copy()
    if leaf_z is not None and leaf_cover_u is not None:
        leaf = u < leaf_cover_u
        z = np.where(leaf & (leaf_z < z), leaf_z, z)
        visible &= ~leaf
    mm = z * 1000.0 + rng.normal(scale=noise_mm, size=z.shape) if noise_mm else z * 1000.0
    depth = np.round(mm).astype(np.uint16)
    if holes:
        depth[rng.random(depth.shape) < holes] = 0
    return Scene(depth, amodal, visible, c, radius)
