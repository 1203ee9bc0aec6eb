"""RealSense D415-like depth: planar depth in uint16 millimetres with stereo noise and holes.

Noise: active stereo measures disparity d = f b / z with a sub-pixel matching error of ``subpixel_px``, so the
depth RMS error grows with the square of depth: sigma_z = z^2 * subpixel / (f * b) (Intel's depth-RMS model,
D415: b = 55 mm, subpixel ~0.08 px). The error is drawn once per pixel, plus a low-frequency component so
that flat surfaces look wavy rather than salt-and-pepper, as on the real sensor.

Holes (0 = no data, as the driver reports): outside [min_z, max_z] (sky, too close), at depth
discontinuities (the left-camera occlusion band of a stereo pair and matcher failure at edges), at grazing
angles where the surface normal is nearly perpendicular to the ray, and a sparse random dropout.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np

from harvest_core.rules import Range, check_fields
from harvest_sim.camera import Intrinsics
from harvest_sim.validation import require


@dataclass(frozen=True)
class DepthNoiseConfig:
    enabled: bool = True
    baseline_m: Annotated[float, Range(ge=0.001, le=1.0)] = 0.055
    subpixel_px: Annotated[float, Range(ge=0.0, le=2.0)] = 0.08
    min_depth_m: float = 0.16
    max_depth_m: float = 10.0
    # hole where neighbouring depths differ by more than 4 % of depth
    edge_jump_fraction: Annotated[float, Range(ge=0.0, le=1.0)] = 0.04
    edge_band_px: Annotated[int, Range(ge=0, le=20)] = 2  # width of the hole band at a discontinuity
    # hole where the surface is seen more obliquely than this
    grazing_angle_deg: Annotated[float, Range(ge=0.0, le=90.0)] = 78.0
    dropout_fraction: Annotated[float, Range(ge=0.0, le=1.0)] = 0.002
    # share of the variance in a smooth (blurred) component
    low_freq_fraction: Annotated[float, Range(ge=0.0, le=1.0)] = 0.5

    def __post_init__(self) -> None:
        check_fields(self, "depth_noise.")  # the declared ranges
        require(
            0.0 < self.min_depth_m < self.max_depth_m <= 65.0,
            "depth_noise.min_depth_m/max_depth_m",
            "need 0 < min < max <= 65 m (uint16 millimetres)",
        )

    def sigma_m(self, depth_m: np.ndarray | float, fx: float) -> np.ndarray | float:
        """Depth RMS error at a depth (metres)."""
        return np.asarray(depth_m) ** 2 * self.subpixel_px / (fx * self.baseline_m)


def _grazing_mask(depth: np.ndarray, intr: Intrinsics, max_angle_deg: float) -> np.ndarray:
    """Pixels whose surface normal (from depth gradients) makes more than max_angle with the view ray."""
    h, w = depth.shape
    u = (np.arange(w, dtype=np.float32) - intr.cx) / intr.fx
    v = (np.arange(h, dtype=np.float32) - intr.cy) / intr.fy
    x = depth * u[None, :]
    y = depth * v[:, None]
    pts = np.stack([x, y, depth], axis=-1)
    du = np.zeros_like(pts)
    dv = np.zeros_like(pts)
    du[:, 1:-1] = pts[:, 2:] - pts[:, :-2]
    dv[1:-1] = pts[2:] - pts[:-2]
    n = np.cross(du, dv)
    norm = np.linalg.norm(n, axis=-1)
    ray = pts / np.maximum(np.linalg.norm(pts, axis=-1, keepdims=True), 1e-9)
    cos = np.abs(np.sum(n * ray, axis=-1)) / np.maximum(norm, 1e-12)
    return (norm > 0) & (cos < np.cos(np.radians(max_angle_deg)))


def apply_depth_noise(
    depth_m: np.ndarray, intr: Intrinsics, cfg: DepthNoiseConfig, rng: np.random.Generator
) -> np.ndarray:
    """Clean planar depth (metres, inf = no surface) -> D415-like uint16 millimetres (0 = no data)."""
    depth = depth_m.astype(np.float32)
    valid = np.isfinite(depth) & (depth >= cfg.min_depth_m) & (depth <= cfg.max_depth_m)
    filled = np.where(valid, depth, 0.0).astype(np.float32)
    if not cfg.enabled:
        return np.where(valid, np.round(filled * 1000.0), 0).astype(np.uint16)
    sigma = np.asarray(cfg.sigma_m(filled, intr.fx), dtype=np.float32)
    white = rng.standard_normal(depth.shape).astype(np.float32)
    smooth: np.ndarray = cv2.GaussianBlur(rng.standard_normal(depth.shape).astype(np.float32), (0, 0), 6.0)
    smooth /= max(float(smooth.std()), 1e-6)
    a = np.sqrt(cfg.low_freq_fraction)
    noisy = filled + sigma * (a * smooth + np.sqrt(1 - cfg.low_freq_fraction) * white)

    holes = ~valid
    # Depth discontinuities: compare each pixel with its 3x3 neighbourhood extremes.
    big = np.where(valid, filled, 1e3).astype(np.float32)
    kernel = np.ones((3, 3), np.uint8)
    local_max = cv2.dilate(big, kernel)
    local_min = cv2.erode(big, kernel)
    edges = (local_max - local_min) > cfg.edge_jump_fraction * np.maximum(filled, cfg.min_depth_m)
    if cfg.edge_band_px > 1:
        edges = cv2.dilate(edges.astype(np.uint8), np.ones((1, cfg.edge_band_px), np.uint8)).astype(bool)
    holes |= edges & valid
    holes |= _grazing_mask(filled, intr, cfg.grazing_angle_deg) & valid
    holes |= rng.random(depth.shape) < cfg.dropout_fraction
    out = np.round(np.clip(noisy, 0.0, 65.535) * 1000.0)
    out[holes] = 0
    return out.astype(np.uint16)
