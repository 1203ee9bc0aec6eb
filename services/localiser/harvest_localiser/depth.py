"""The two depth strategies: where along the viewing ray the fruit is.

``paper``  — the depth at the picking pixel (paper, Sec. IV-C), a hole filled from the nearest valid
             neighbours. Under occlusion the amodal picking pixel often lies on the occluding leaf, so the point
             lands in front of the fruit; without occlusion it is the fruit's front surface, not its centre.
``robust`` — a sphere model fitted to the fruit's own visible surface inside the amodal mask:
  1. the mask's outline (pixels on the image border excluded, so clipped fruit work) gives the cone of rays
     tangent to the fruit: axis ``n`` and angular radius ``alpha`` (a plane fit to the outline's unit rays);
  2. each valid depth sample inside the mask (ray ``d``, range ``t``) would put a sphere tangent to that cone
     at centre distance D = t / (cos th - sqrt(sin^2 alpha - sin^2 th)), th = angle(d, n). Samples on the fruit
     agree on D; occluding leaves give smaller, smeared values, background (mask overshoot) larger ones;
  3. D is the farthest well-supported cluster of these values inside the prior window given by the fruit radius
     range (leaves only ever hide the fruit from the front, so the fruit is the far end of what the amodal mask
     sees), refined by the median of its inliers;
  4. centre = D n, radius = D sin alpha, front surface = (D - radius) n. The share of in-mask samples in front
     of the fruit estimates the occlusion.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from harvest_core.camera import PinholeCamera

from .config import LocalisationConfig, PaperDepthConfig, RobustDepthConfig
from .errors import NO_DEPTH, Rejected
from .picking import PickingPixel

# A cluster farther than the densest one is taken as the fruit when it has at least this share of its support.
_FAR_CLUSTER_SHARE = 0.15
# Outline pixels are the mask's own boundary pixels, about half a pixel inside the true silhouette.
_OUTLINE_INSET_PX = 0.5


@dataclass(frozen=True)
class DepthEstimate:
    strategy: str
    depth_m: float  # planar depth used (paper: at the picking pixel; robust: front surface)
    front_camera: np.ndarray  # the fruit's front surface point, optical frame: the published picking point
    centre_camera: np.ndarray  # the fruit's centre, optical frame (paper: front + one apparent radius)
    radius_m: float  # fruit radius estimate (0 if unknown)
    support: float  # 0..1, how well the depth is supported
    occlusion_estimate: float  # 0..1 from depth, -1 unknown
    n_inliers: int = 0


@dataclass(frozen=True)
class MaskCrop:
    """An amodal mask as a crop at (x0, y0) of a width x height image."""

    crop: np.ndarray
    x0: int
    y0: int
    width: int
    height: int

    @property
    def area_px(self) -> int:
        return int(np.count_nonzero(self.crop))


def _valid_range(z_m: np.ndarray, cfg: LocalisationConfig) -> np.ndarray:
    return (z_m >= cfg.min_depth_m) & (z_m <= cfg.max_depth_m)


def paper_depth(depth_mm: np.ndarray, pick: PickingPixel, cam: PinholeCamera, cfg: LocalisationConfig) -> DepthEstimate:
    """Depth at the picking pixel; a hole takes the median of the valid depths in the smallest window around it."""
    pcfg: PaperDepthConfig = cfg.paper
    h, w = depth_mm.shape
    ui, vi = int(round(pick.u)), int(round(pick.v))
    z = None
    support = 1.0
    for r in range(0, pcfg.hole_search_px + 1):
        win = depth_mm[max(vi - r, 0) : min(vi + r + 1, h), max(ui - r, 0) : min(ui + r + 1, w)]
        zs = win[win > 0].astype(float) / 1000.0
        zs = zs[_valid_range(zs, cfg)]
        if zs.size:
            z = float(np.median(zs))
            support = 1.0 if r == 0 else 0.5
            break
    if z is None:
        raise Rejected(NO_DEPTH, f"no valid depth within {pcfg.hole_search_px} px of ({ui}, {vi})")
    point = cam.back_project(np.array([pick.u, pick.v]), z)
    # The paper stops at the surface; its centre is one apparent radius further along the ray (for comparison).
    radius = pick.clearance_px * z / cam.fx
    centre = point + radius * point / np.linalg.norm(point)
    return DepthEstimate("paper", z, point, centre, radius, support, -1.0)


def _outline_px(m: MaskCrop) -> np.ndarray:
    """(N, 2) full-frame pixel coordinates of the mask outline, without points on the image border."""
    padded = cv2.copyMakeBorder(m.crop.astype(np.uint8), 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    contours, _ = cv2.findContours(padded, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    pts = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(float) - 1.0 + [m.x0, m.y0]
    inside = (pts[:, 0] > 0) & (pts[:, 1] > 0) & (pts[:, 0] < m.width - 1) & (pts[:, 1] < m.height - 1)
    return pts[inside]


def fit_cone(m: MaskCrop, cam: PinholeCamera) -> tuple[np.ndarray, float]:
    """Axis (unit, optical frame) and angular radius of the cone of rays tangent to the fruit."""
    outline = _outline_px(m)
    fit = None
    if len(outline) >= 12:
        rays = cam.rays(outline)
        # Rays on a circular cone lie on a plane n . d = cos(alpha): least squares for n / cos(alpha).
        sol, _, rank, sv = np.linalg.lstsq(rays, np.ones(len(rays)), rcond=None)
        norm = float(np.linalg.norm(sol))
        # A short arc (heavily clipped fruit) leaves the fit ill-conditioned: fall back to the area disc.
        if rank == 3 and sv[-1] > 1e-3 * sv[0] and norm > 1.0:
            axis = sol / norm
            alpha = math.acos(min(1.0 / norm, 1.0))
            spread = np.degrees(np.arccos(np.clip(rays @ axis, -1, 1)))
            if np.std(spread) < 0.25 * math.degrees(alpha) + 0.2:
                fit = axis, alpha
    if fit is None:
        rows, cols = np.nonzero(m.crop)
        centre = np.array([cols.mean() + m.x0, rows.mean() + m.y0])
        axis = cam.rays(centre)
        alpha = math.atan(math.sqrt(m.area_px / math.pi) / cam.fx)
        return axis, alpha
    axis, alpha = fit
    return axis, alpha + _OUTLINE_INSET_PX / cam.fx


def centre_distances(t_m: np.ndarray, cos_th: np.ndarray, alpha: float) -> np.ndarray:
    """Distance to the centre of the sphere tangent to the cone (half-angle alpha) hit at range t on a ray at th."""
    sin2_th = np.clip(1.0 - cos_th**2, 0.0, None)
    root = np.sqrt(np.clip(math.sin(alpha) ** 2 - sin2_th, 0.0, None))
    return t_m / (cos_th - root)


def robust_depth(
    depth_mm: np.ndarray, m: MaskCrop, pick: PickingPixel, cam: PinholeCamera, cfg: LocalisationConfig
) -> DepthEstimate:
    rcfg: RobustDepthConfig = cfg.robust
    axis, alpha = fit_cone(m, cam)
    rows, cols = np.nonzero(m.crop)
    if rows.size > rcfg.max_samples:  # a regular subsample: same statistics, bounded cost for near fruit
        step = -(-rows.size // rcfg.max_samples)
        rows, cols = rows[::step], cols[::step]
    u = cols + m.x0
    v = rows + m.y0
    z = depth_mm[v, u].astype(float) / 1000.0
    ok = (z > 0) & _valid_range(z, cfg)
    rays = cam.rays(np.stack([u[ok], v[ok]], axis=-1).astype(float))
    cos_th = rays @ axis
    core = cos_th >= math.cos(rcfg.core_fraction * alpha)
    rays, cos_th, zs = rays[core], cos_th[core], z[ok][core]
    if zs.size < rcfg.min_inliers:
        raise Rejected(NO_DEPTH, f"{zs.size} valid depth samples inside the mask (need {rcfg.min_inliers})")
    dist = centre_distances(zs / rays[:, 2], cos_th, alpha)
    s = math.sin(alpha)
    d_lo, d_hi = rcfg.fruit_radius_min_m / s, rcfg.fruit_radius_max_m / s
    half = np.maximum(rcfg.band_m, 3.0 * rcfg.noise_per_m * dist**2)
    cand = np.sort(dist[(dist >= d_lo - half) & (dist <= d_hi + half)])
    if cand.size < rcfg.min_inliers:
        raise Rejected(
            NO_DEPTH,
            f"no fruit surface: {cand.size} samples fit a {rcfg.fruit_radius_min_m}-{rcfg.fruit_radius_max_m} m fruit",
        )
    width = 2.0 * np.maximum(rcfg.band_m, 3.0 * rcfg.noise_per_m * cand**2)
    counts = np.searchsorted(cand, cand + width, side="right") - np.arange(cand.size)
    best = int(counts.max())
    if best < rcfg.min_inliers:
        raise Rejected(NO_DEPTH, f"the fruit surface has {best} consistent samples (need {rcfg.min_inliers})")
    # Farthest window start with enough support; its window is the fruit's cluster.
    strong = np.flatnonzero(counts >= max(rcfg.min_inliers, _FAR_CLUSTER_SHARE * best))
    i = int(strong[-1])
    d = float(np.median(cand[i : i + counts[i]]))
    for _ in range(3):  # re-centre on the cluster (the window may start on its near tail)
        hw = max(rcfg.band_m, 3.0 * rcfg.noise_per_m * d * d)
        inl = np.abs(dist - d) <= hw
        d = float(np.median(dist[inl]))
    hw = max(rcfg.band_m, 3.0 * rcfg.noise_per_m * d * d)
    n_in = int(np.count_nonzero(np.abs(dist - d) <= hw))
    n_front = int(np.count_nonzero(dist < d - hw))
    radius = d * s
    centre = d * axis
    front = (d - radius) * axis
    support = min(1.0, n_in / rcfg.full_support_inliers)
    occlusion = n_front / max(n_in + n_front, 1)
    return DepthEstimate("robust", float(front[2]), front, centre, radius, support, occlusion, n_in)


def estimate_depth(
    depth_mm: np.ndarray,
    m: MaskCrop,
    pick: PickingPixel,
    cam: PinholeCamera,
    cfg: LocalisationConfig,
    strategy: str | None = None,
) -> DepthEstimate:
    strategy = strategy or cfg.depth_strategy
    if strategy == "paper":
        return paper_depth(depth_mm, pick, cam, cfg)
    if strategy == "robust":
        return robust_depth(depth_mm, m, pick, cam, cfg)
    raise ValueError(f"unknown depth strategy {strategy!r}")
