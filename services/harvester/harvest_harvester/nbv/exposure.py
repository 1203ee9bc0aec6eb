"""How much of a fruit a camera position would see, predicted from one depth image of the canopy.

Pure (numpy). The depth image is the scene as the first view saw it: every valid pixel is a surface point.
For a candidate camera position the fruit (a sphere: the localiser's centre and radius) is sampled on its
surface (a Fibonacci lattice); each sample facing the candidate is weighted by its projected area there
(cos of the angle between its normal and the ray to the camera), and the ray from the sample to the camera is
marched in steps of ``step_m``. A ray is blocked when one of its points lies on a surface the depth image
observed (projects to a pixel whose depth is within ``surface_tol_m`` of the point's own depth) that is not
the fruit (farther than ``fruit_margin_m`` from its sphere). The predicted exposure is the weighted share of
unblocked samples: the visible share of the fruit's silhouette, the quantity the occlusion ratio measures
(``1 - occlusion``).

Space the depth image did not see (behind its surfaces, outside its field of view) is taken as free: the
prediction is optimistic about leaves hidden behind other leaves, which a look from there reveals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from harvest_core.camera import PinholeCamera


@dataclass(frozen=True)
class DepthView:
    """One depth image with its camera: planar depth in metres (0 = no data) and ``t_base_camera``."""

    depth_m: np.ndarray  # (H, W)
    camera: PinholeCamera
    t_base_camera: np.ndarray  # 4x4, optical frame in the base frame

    def __post_init__(self) -> None:
        if self.depth_m.shape != (self.camera.height, self.camera.width):
            raise ValueError(
                f"depth image {self.depth_m.shape} does not match the camera's {self.camera.height}x{self.camera.width}"
            )

    @classmethod
    def from_mm(cls, depth_mm: np.ndarray, camera: PinholeCamera, t_base_camera: np.ndarray) -> DepthView:
        return cls(np.asarray(depth_mm, dtype=float) / 1000.0, camera, np.asarray(t_base_camera, dtype=float))


def sphere_samples(centre_m, radius_m: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` near-uniform points on the sphere (Fibonacci lattice) and their outward normals."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    s = np.sqrt(1.0 - z * z)
    normals = np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)
    return np.asarray(centre_m, dtype=float) + radius_m * normals, normals


def predicted_exposure(
    view: DepthView,
    centre_m,
    radius_m: float,
    camera_position_m,
    *,
    n_samples: int = 400,
    step_m: float = 0.003,
    surface_tol_m: float = 0.008,
    fruit_margin_m: float = 0.012,
    near_m: float = 0.03,
) -> float:
    """Predicted visible share (0..1) of the fruit at ``centre_m`` / ``radius_m`` from ``camera_position_m``
    (base frame), given the surfaces ``view`` observed. ``near_m``: the last stretch before the camera is not
    tested (the lens itself)."""
    c = np.asarray(centre_m, dtype=float)
    cam = np.asarray(camera_position_m, dtype=float)
    pts, normals = sphere_samples(c, radius_m, n_samples)
    to_cam = cam - pts
    dist = np.linalg.norm(to_cam, axis=1)
    dirs = to_cam / dist[:, None]
    w = np.einsum("ij,ij->i", normals, dirs)
    facing = w > 0
    pts, dirs, dist, w = pts[facing], dirs[facing], dist[facing], w[facing]
    if w.sum() <= 0:
        return 0.0
    t = np.arange(0.0, float(dist.max()), step_m)
    x = pts[:, None, :] + t[None, :, None] * dirs[:, None, :]  # (S, T, 3)
    on_ray = t[None, :] < (dist[:, None] - near_m)
    off_fruit = np.linalg.norm(x - c, axis=2) > radius_m + fruit_margin_m
    t_cam_base = np.linalg.inv(view.t_base_camera)
    xc = x @ t_cam_base[:3, :3].T + t_cam_base[:3, 3]
    z = xc[..., 2]
    ahead = z > 1e-3
    cam_model = view.camera
    uv = cam_model.project(np.where(ahead[..., None], xc, np.array([0.0, 0.0, 1.0])))
    u = np.rint(uv[..., 0]).astype(np.int64)
    v = np.rint(uv[..., 1]).astype(np.int64)
    in_image = ahead & (u >= 0) & (u < cam_model.width) & (v >= 0) & (v < cam_model.height)
    z_obs = np.zeros_like(z)
    z_obs[in_image] = view.depth_m[v[in_image], u[in_image]]
    on_surface = in_image & (z_obs > 0) & (np.abs(z - z_obs) < surface_tol_m)
    blocked = np.any(on_surface & on_ray & off_fruit, axis=1)
    return float(w[~blocked].sum() / w.sum())
