"""Procedural artificial citrus tree: trunk, branches, a leaf shell, and fruits on low-resistance fixtures.

The layout is pure numpy (no MuJoCo) so it can be seeded, inspected and tested on its own; ``mjcf`` turns it
into a MuJoCo scene. Frames: the robot base frame (x towards the tree, z up, floor at z = 0).

Why a leaf *shell*: citrus canopies carry most leaves in the outer 10-20 cm, and the paper mounts the
target fruits on the outer periphery (Section IV), so the camera mostly sees shell leaves and fruits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated

import numpy as np

from harvest_core.rules import Interval, OneOf, Range, check_fields
from harvest_core.transforms import quat_wxyz_from_matrix as quat_from_matrix

# Fruit colour from green (unripe) through yellow to orange (ripe), linear RGB in [0, 1].
_RIPENESS_STOPS = np.array(
    [
        [0.30, 0.50, 0.10],
        [0.62, 0.66, 0.08],
        [0.93, 0.62, 0.05],
        [0.95, 0.42, 0.03],
    ]
)


def fruit_colour(ripeness: float) -> np.ndarray:
    """RGB of a citrus peel at ripeness in [0, 1] (0 green, 1 deep orange)."""
    t = float(np.clip(ripeness, 0.0, 1.0)) * (len(_RIPENESS_STOPS) - 1)
    i = min(int(t), len(_RIPENESS_STOPS) - 2)
    return (1 - (t - i)) * _RIPENESS_STOPS[i] + (t - i) * _RIPENESS_STOPS[i + 1]


@dataclass(frozen=True)
class Box3:
    """Axis-aligned box in the base frame, metres."""

    x: tuple[float, float]
    y: tuple[float, float]
    z: tuple[float, float]

    def contains(self, p: np.ndarray) -> bool:
        return bool(
            self.x[0] <= p[0] <= self.x[1] and self.y[0] <= p[1] <= self.y[1] and self.z[0] <= p[2] <= self.z[1]
        )


# The Panda reaches these with the paper's fixed orientation (approach along base +x); see docs/sim.md.
PANDA_FRUIT_BOX = Box3(x=(0.45, 0.70), y=(-0.30, 0.30), z=(0.30, 0.70))


@dataclass(frozen=True)
class TreeConfig:
    """Shape of one artificial tree. Ranges are (min, max) sampled per tree."""

    trunk_xy_m: tuple[float, float] = (0.98, 0.0)
    trunk_radius_m: Annotated[float, Range(ge=0.005, le=0.3)] = 0.035
    canopy_centre_m: tuple[float, float, float] = (0.98, 0.0, 0.62)
    canopy_radii_m: Annotated[tuple[float, float, float], Range(gt=0.05)] = (0.40, 0.55, 0.42)
    n_branches: Annotated[int, Range(ge=1, le=64)] = 10
    n_leaves: Annotated[int, Range(ge=0, le=5000)] = 550
    leaf_length_m: Annotated[tuple[float, float], Interval(0.01, 0.3)] = (0.055, 0.10)
    n_leaf_meshes: Annotated[int, Range(ge=1, le=32)] = 5
    n_fruits: Annotated[int, Range(ge=0, le=200)] = 8
    fruit_diameter_m: Annotated[tuple[float, float], Interval(0.02, 0.2)] = (0.06, 0.09)
    fruit_oblateness: Annotated[tuple[float, float], Interval(0.5, 1.2)] = (0.86, 0.98)  # polar / equatorial radius
    ripeness: Annotated[tuple[float, float], Interval(0.0, 1.0)] = (0.0, 1.0)
    # "front": fruits on the robot-facing periphery inside ``fruit_box`` (harvesting); "all": anywhere on the
    # canopy surface (dataset variety).
    fruit_region: Annotated[str, OneOf(("front", "all"))] = "front"
    fruit_box: Box3 = PANDA_FRUIT_BOX
    # Fruit centre relative to the canopy envelope, in equatorial radii (> 0: hanging outside the leaves).
    fruit_offset_radii: Annotated[tuple[float, float], Interval(-5.0, 5.0)] = (0.2, 0.9)
    fruit_clearance_m: float = 0.025  # min gap between fruit surfaces
    leaf_fruit_clearance_m: float = 0.03  # leaf centres keep this far from fruit surfaces

    def __post_init__(self) -> None:
        check_fields(self, "tree.")  # the declared ranges


@dataclass
class Fruit:
    centre: np.ndarray  # (3,) base frame
    quat_wxyz: np.ndarray  # (4,) orientation of the ellipsoid axes (MuJoCo order w, x, y, z)
    radii: np.ndarray  # (3,) semi-axes, metres (z = polar axis)
    rgb: np.ndarray  # (3,) peel colour
    stem_top: np.ndarray  # (3,) where the fixture holds the fruit's stem


@dataclass
class TreeLayout:
    """Everything the scene builder needs; arrays so that the dataset can re-randomise cheaply."""

    trunk_fromto: np.ndarray  # (6,)
    trunk_radius: float
    branch_fromto: np.ndarray  # (B, 6)
    branch_radius: np.ndarray  # (B,)
    leaf_pos: np.ndarray  # (L, 3)
    leaf_quat: np.ndarray  # (L, 4) wxyz; leaf mesh: length along x, normal along z
    leaf_mesh: np.ndarray  # (L,) index into leaf_mesh_sizes
    leaf_rgb: np.ndarray  # (L, 3)
    leaf_mesh_sizes: np.ndarray  # (M, 2) length, width in metres
    fruits: list[Fruit] = field(default_factory=list)


def frame_from_normal(normal: np.ndarray, spin_rad: float) -> np.ndarray:
    """Rotation whose z axis is ``normal`` and whose x axis is spun by ``spin_rad`` about it."""
    z = normal / np.linalg.norm(normal)
    helper = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = math.cos(spin_rad), math.sin(spin_rad)
    return np.stack([c * x + s * y, -s * x + c * y, z], axis=1)


def _canopy_surface(cfg: TreeConfig, direction: np.ndarray) -> np.ndarray:
    """Point where a ray from the canopy centre along ``direction`` meets the canopy envelope."""
    d = direction / np.linalg.norm(direction)
    radii = np.asarray(cfg.canopy_radii_m)
    scale = 1.0 / math.sqrt(float(np.sum((d / radii) ** 2)))
    return np.asarray(cfg.canopy_centre_m) + scale * d


def _random_direction(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _closest_point_on_segment(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ab = b - a
    t = float(np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-12), 0.0, 1.0))
    return a + t * ab


def _sample_fruits(cfg: TreeConfig, rng: np.random.Generator) -> list[Fruit]:
    fruits: list[Fruit] = []
    centre = np.asarray(cfg.canopy_centre_m)
    for _ in range(cfg.n_fruits * 400):  # rejection sampling: the reachable, in-view box is small
        if len(fruits) >= cfg.n_fruits:
            break
        d = _random_direction(rng)
        if cfg.fruit_region == "front":
            d[0] = -abs(d[0]) - 0.6  # robot-facing side
            d /= np.linalg.norm(d)
        r_eq = 0.5 * rng.uniform(*cfg.fruit_diameter_m)
        radii = np.array([r_eq, r_eq, r_eq * rng.uniform(*cfg.fruit_oblateness)])
        # Hang on the periphery: centre a little outside the envelope so the fruit is not buried in leaves.
        p = _canopy_surface(cfg, d) + d * rng.uniform(*cfg.fruit_offset_radii) * r_eq
        if p[2] - radii[2] < 0.05:
            continue
        if cfg.fruit_region == "front" and not cfg.fruit_box.contains(p):
            continue
        if any(np.linalg.norm(p - f.centre) < r_eq + f.radii[0] + cfg.fruit_clearance_m for f in fruits):
            continue
        tilt = rng.normal(scale=0.15, size=2)
        rot = frame_from_normal(np.array([tilt[0], tilt[1], 1.0]), rng.uniform(0, 2 * np.pi))
        rgb = np.clip(fruit_colour(rng.uniform(*cfg.ripeness)) * rng.uniform(0.9, 1.08, size=3), 0.0, 1.0)
        top = p + rot[:, 2] * radii[2]
        inward = centre - p
        inward[2] = 0.0
        stem_dir = np.array([0.0, 0.0, 1.0]) + 0.35 * inward / max(float(np.linalg.norm(inward)), 1e-9)
        stem_top = top + stem_dir / np.linalg.norm(stem_dir) * rng.uniform(0.03, 0.06)
        fruits.append(Fruit(centre=p, quat_wxyz=quat_from_matrix(rot), radii=radii, rgb=rgb, stem_top=stem_top))
    return fruits


def generate_tree(cfg: TreeConfig, rng: np.random.Generator) -> TreeLayout:
    """Sample a tree; the same config and generator state give the same tree."""
    centre = np.asarray(cfg.canopy_centre_m)
    trunk_base = np.array([cfg.trunk_xy_m[0], cfg.trunk_xy_m[1], 0.0])
    trunk_top = np.array([centre[0], centre[1], centre[2] + 0.6 * cfg.canopy_radii_m[2]])
    branches: list[tuple[np.ndarray, np.ndarray, float]] = []
    for i in range(cfg.n_branches):
        h = rng.uniform(0.25, 0.9)
        start = trunk_base + h * (trunk_top - trunk_base)
        az = 2 * np.pi * (i + rng.uniform(-0.3, 0.3)) / cfg.n_branches
        el = rng.uniform(0.15, 0.8)
        d = np.array([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
        end = start + 0.92 * (np.linalg.norm(_canopy_surface(cfg, d) - centre)) * d
        radius = cfg.trunk_radius_m * rng.uniform(0.3, 0.5)
        branches.append((start, end, radius))
        for _ in range(rng.integers(2, 4)):  # secondary branches towards the shell
            s = start + rng.uniform(0.35, 0.85) * (end - start)
            d2 = d + rng.normal(scale=0.6, size=3)
            d2 /= np.linalg.norm(d2)
            e2 = s + rng.uniform(0.6, 1.0) * max(float(np.linalg.norm(_canopy_surface(cfg, d2) - s)), 0.05) * d2
            branches.append((s, e2, radius * rng.uniform(0.4, 0.7)))

    fruits = _sample_fruits(cfg, rng)
    # Twig from each fruit's fixture to the nearest branch so that fruits do not float.
    segs = [(a, b) for a, b, _ in branches] + [(trunk_base, trunk_top)]
    for f in fruits:
        best = min(
            (_closest_point_on_segment(f.stem_top, a, b) for a, b in segs),
            key=lambda q: float(np.linalg.norm(q - f.stem_top)),
        )
        branches.append((f.stem_top, best, 0.004))

    sizes = np.stack(
        [np.linspace(*cfg.leaf_length_m, cfg.n_leaf_meshes), np.linspace(*cfg.leaf_length_m, cfg.n_leaf_meshes) * 0.45],
        axis=1,
    )
    leaf_pos: list[np.ndarray] = []
    leaf_quat: list[np.ndarray] = []
    leaf_mesh: list[int] = []
    leaf_rgb: list[np.ndarray] = []
    attempts = 0
    while len(leaf_pos) < cfg.n_leaves and attempts < cfg.n_leaves * 20:
        attempts += 1
        d = _random_direction(rng)
        p = centre + (_canopy_surface(cfg, d) - centre) * rng.uniform(0.72, 1.04)
        if p[2] < 0.12:
            continue
        if any(np.linalg.norm(p - f.centre) < f.radii.max() + cfg.leaf_fruit_clearance_m for f in fruits):
            continue
        normal = d + rng.normal(scale=0.7, size=3)
        rot = frame_from_normal(normal, rng.uniform(0, 2 * np.pi))
        leaf_pos.append(p)
        leaf_quat.append(quat_from_matrix(rot))
        leaf_mesh.append(int(rng.integers(0, cfg.n_leaf_meshes)))
        green = np.array([0.10, 0.32, 0.06]) * rng.uniform(0.6, 1.35) + rng.normal(scale=0.02, size=3)
        leaf_rgb.append(np.clip(green, 0.02, 1.0))

    return TreeLayout(
        trunk_fromto=np.concatenate([trunk_base, trunk_top]),
        trunk_radius=cfg.trunk_radius_m,
        branch_fromto=np.array([np.concatenate([a, b]) for a, b, _ in branches]).reshape(-1, 6),
        branch_radius=np.array([r for _, _, r in branches]),
        leaf_pos=np.array(leaf_pos).reshape(-1, 3),
        leaf_quat=np.array(leaf_quat).reshape(-1, 4),
        leaf_mesh=np.array(leaf_mesh, dtype=int),
        leaf_rgb=np.array(leaf_rgb).reshape(-1, 3),
        leaf_mesh_sizes=sizes,
        fruits=fruits,
    )
