"""Randomised eye-in-hand views of random trees: the image source of the dataset generator.

One ``ViewScene`` compiles one tree (a few tens of ms) and renders many views of it, re-randomising what is
cheap to change in place: camera pose, lights, fruit colour, which canopy leaves are present (leaf
density), and occluder leaves placed by the ``OcclusionController``. Every view is a pure function of
(tree seed, view seed): the scene restores the tree's base state before each view, so a resumed run
renders exactly the images an uninterrupted one would.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace
from typing import Annotated

import numpy as np

from harvest_core.rules import UNIT, Interval, check_fields
from harvest_sim.camera import R_MUJOCOCAM_OPTICAL, Intrinsics, look_at_optical
from harvest_sim.domain import DomainRandomisation, FactorStreams, SceneHandles, postprocess_image, randomise_scene
from harvest_sim.mjcf import HIDDEN_POS, PEEL_TEXTURE_POOL, SceneStyle, build_scene_xml
from harvest_sim.occlusion import (
    FruitHandle,
    FruitView,
    OcclusionController,
    OcclusionLevel,
    ViewMeter,
)
from harvest_sim.render import SceneRenderer
from harvest_sim.tree import TreeConfig, TreeLayout, generate_tree, quat_from_matrix
from harvest_sim.validation import require

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ViewRandomisation:
    """Ranges for per-tree and per-view randomisation (dataset variety)."""

    leaves_per_tree: tuple[int, int] = (1100, 2200)
    fruits_per_tree: tuple[int, int] = (10, 24)
    canopy_scale: tuple[float, float] = (0.8, 1.25)
    leaf_keep_fraction: Annotated[tuple[float, float], Interval(0.0, 1.0)] = (0.75, 1.0)
    camera_distance_m: Annotated[tuple[float, float], Interval(0.1, 5.0)] = (0.25, 0.65)
    camera_azimuth_jitter_deg: float = 35.0
    camera_elevation_deg: tuple[float, float] = (-20.0, 25.0)
    camera_roll_deg: float = 12.0
    # Share of views rolled by -90 deg (a camera mounted sideways). The hand-eye convention mounts the
    # eye-in-hand camera upright at the paper orientation (docs/conventions.md), so none by default.
    hand_roll_fraction: Annotated[float, UNIT] = 0.0
    aim_jitter_px: float = 90.0
    sun_elevation_deg: tuple[float, float] = (15.0, 85.0)
    sun_intensity: tuple[float, float] = (0.3, 0.9)
    ambient: tuple[float, float] = (0.18, 0.45)
    targets_per_view: tuple[int, int] = (2, 5)
    # Occlusion classes requested for target fruits; natural canopy occlusion adds low/medium/high, so the
    # default request leans towards zero to keep the four classes balanced.
    target_level_weights: tuple[float, float, float, float] = (0.4, 0.3, 0.2, 0.1)
    # Appearance factors aimed at real orchard photos (harvest_sim.domain), each switchable.
    domain: DomainRandomisation = field(default_factory=DomainRandomisation)

    def __post_init__(self) -> None:
        check_fields(self, "randomisation.")  # the declared ranges
        require(
            len(self.target_level_weights) == 4 and sum(self.target_level_weights) > 0,
            "randomisation.target_level_weights",
            "must be 4 non-negative weights with a positive sum",
        )


def random_tree_config(rng: np.random.Generator, rnd: ViewRandomisation) -> TreeConfig:
    s = rng.uniform(*rnd.canopy_scale)
    base = TreeConfig()
    ripe_lo = rng.uniform(0.0, 0.8)
    rx, ry, rz = (r * s * rng.uniform(0.9, 1.1) for r in base.canopy_radii_m)
    return replace(
        base,
        canopy_radii_m=(rx, ry, rz),
        canopy_centre_m=(base.canopy_centre_m[0], base.canopy_centre_m[1], 0.55 + 0.1 * s),
        n_branches=int(rng.integers(7, 14)),
        n_leaves=int(rng.integers(*rnd.leaves_per_tree)),
        n_fruits=int(rng.integers(*rnd.fruits_per_tree)),
        ripeness=(ripe_lo, min(1.0, ripe_lo + rng.uniform(0.15, 0.6))),
        fruit_region="all",
        fruit_offset_radii=(-0.6, 0.9),
    )


def random_style(rng: np.random.Generator) -> SceneStyle:
    backdrop = str(rng.choice(["orchard", "orchard", "lab", "none"]))
    overcast = rng.random() < 0.35
    sky_top = rng.uniform(0.7, 0.85, 3) if overcast else np.array([0.30, 0.50, 0.85]) * rng.uniform(0.8, 1.15)
    sky_bottom = rng.uniform(0.8, 0.95, 3)
    soil = np.array([0.42, 0.36, 0.27]) * rng.uniform(0.6, 1.2)
    grass = np.array([0.25, 0.38, 0.14]) * rng.uniform(0.6, 1.2)
    ground = soil if rng.random() < 0.5 else grass
    return SceneStyle(
        backdrop=backdrop,
        sky_top_rgb=tuple(np.clip(sky_top, 0, 1)),
        sky_bottom_rgb=tuple(sky_bottom),
        ground_rgb=tuple(np.clip(ground, 0, 1)),
        wall_rgb=tuple(rng.uniform(0.55, 0.9) * np.ones(3)),
        backdrop_seed=int(rng.integers(1 << 31)),
        basket=False,
    )


@dataclass
class RenderedView:
    rgb: np.ndarray  # uint8 HxWx3, camera post-processing applied
    fruits: list[FruitView]
    t_world_camera: np.ndarray
    targets: dict[int, OcclusionLevel] = field(default_factory=dict)


class ViewScene:
    """One compiled tree with its renderer, meter and occlusion controller."""

    def __init__(self, layout: TreeLayout, style: SceneStyle, intrinsics: Intrinsics, rnd: ViewRandomisation) -> None:
        import mujoco

        self._mj = mujoco
        self.layout = layout
        self.intrinsics = intrinsics
        self.rnd = rnd
        self.max_iterations = 2  # correction renders per view: cost vs. how often a request lands in class
        self.model = mujoco.MjModel.from_xml_string(build_scene_xml(layout, style, intrinsics))
        self.data = mujoco.MjData(self.model)
        self.renderer = SceneRenderer(self.model, "view_cam", intrinsics.width, intrinsics.height)
        name2id = lambda name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, name)  # noqa: E731
        self.fruit_handles = [
            FruitHandle(i, name2id(f"fruit_{i}_geom"), (name2id(f"fruit_{i}_geom"), name2id(f"fruit_{i}_calyx")))
            for i in range(len(layout.fruits))
        ]
        self.leaf_ids = [name2id(f"leaf_{j}") for j in range(len(layout.leaf_pos))]
        self.pool_ids = [name2id(f"occluder_{k}") for k in range(style.n_occluder_leaves)]
        self.meter = ViewMeter(self.model, self.renderer, intrinsics, self.fruit_handles)
        branch_ids = [name2id(f"branch_{b}") for b in range(len(layout.branch_fromto))]
        self.controller = OcclusionController(
            self.model, self.meter, self.leaf_ids + branch_ids, self.pool_ids, HIDDEN_POS
        )
        self._base_geom_pos = self.model.geom_pos.copy()
        self._base_geom_quat = self.model.geom_quat.copy()
        self._base_mat_rgba = self.model.mat_rgba.copy()
        self._sun = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_LIGHT, "sun")
        self._cam = self.renderer.camera_id
        self._leaf_ids = np.array(self.leaf_ids, dtype=int)
        self._peel_mats = np.array(
            [
                mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_MATERIAL, f"peel_{i}")
                for i in range(len(layout.fruits))
            ],
            dtype=int,
        )
        mat = lambda name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_MATERIAL, name)  # noqa: E731
        tex = lambda name: mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_TEXTURE, name)  # noqa: E731
        self._dr_handles = SceneHandles(
            sun_light=self._sun,
            leaf_geoms=np.array(self.leaf_ids + self.pool_ids, dtype=int),
            leaf_material=mat("leaf"),
            bark_material=mat("bark"),
            peel_materials=self._peel_mats,
            base_geom_rgba=self.model.geom_rgba.copy(),
            base_mat_rgba=self._base_mat_rgba,
            base_mat_specular=self.model.mat_specular.copy(),
            base_mat_shininess=self.model.mat_shininess.copy(),
            peel_textures=np.array(
                [tex("peel_tex")] + [tex(f"peel_tex_{k}") for k in range(1, PEEL_TEXTURE_POOL)], dtype=int
            ),
            bark_texture=tex("bark_tex"),
            ground_texture=tex("ground_tex"),
            leaf_texture=tex("leaf_tex"),
            base_tex_data=self.model.tex_data.copy(),
            base_mat_texid=self.model.mat_texid.copy(),
        )

    @classmethod
    def random(cls, rng: np.random.Generator, intrinsics: Intrinsics, rnd: ViewRandomisation) -> ViewScene:
        cfg = random_tree_config(rng, rnd)
        layout = generate_tree(cfg, rng)
        return cls(layout, random_style(rng), intrinsics, rnd)

    def close(self) -> None:
        self.renderer.close()

    # --- per-view randomisation ---------------------------------------------------------------------------
    def _reset(self) -> None:
        self.model.geom_pos[:] = self._base_geom_pos
        self.model.geom_quat[:] = self._base_geom_quat
        self.model.mat_rgba[:] = self._base_mat_rgba
        self.controller.reset_pool()

    def _set_camera(self, t_world_camera: np.ndarray) -> None:
        self.model.cam_pos[self._cam] = t_world_camera[:3, 3]
        self.model.cam_quat[self._cam] = quat_from_matrix(t_world_camera[:3, :3] @ R_MUJOCOCAM_OPTICAL)

    def _sample_camera(self, rng: np.random.Generator) -> np.ndarray:
        rnd = self.rnd
        fruit = self.layout.fruits[int(rng.integers(len(self.layout.fruits)))]
        centre = np.asarray(self.layout.trunk_fromto[:3]) * [1, 1, 0] + [0, 0, fruit.centre[2]]
        out = fruit.centre - centre
        az = math.atan2(out[1], out[0]) + math.radians(rng.uniform(-1, 1) * rnd.camera_azimuth_jitter_deg)
        el = math.radians(rng.uniform(*rnd.camera_elevation_deg))
        d = rng.uniform(*rnd.camera_distance_m)
        direction = np.array([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
        eye = fruit.centre + d * direction
        eye[2] = max(eye[2], 0.08)
        # Aim off the fruit so that it is not always in the image centre.
        f = self.intrinsics.fx
        jitter = rng.normal(scale=rnd.aim_jitter_px, size=2) / f * d
        roll = math.radians(rng.uniform(-1, 1) * rnd.camera_roll_deg)
        if rng.random() < rnd.hand_roll_fraction:
            roll -= math.pi / 2
        t = look_at_optical(eye, fruit.centre, roll_rad=roll)
        target = fruit.centre + t[:3, 0] * jitter[0] + t[:3, 1] * jitter[1]
        return look_at_optical(eye, target, roll_rad=roll)

    def _randomise_appearance(self, rng: np.random.Generator, t_wc: np.ndarray) -> FactorStreams:
        eye = t_wc[:3, 3]
        rnd = self.rnd
        m = self.model
        keep = rng.uniform(*rnd.leaf_keep_fraction)
        leaves = self._leaf_ids
        # Leaves brushing the lens would fill the frame; a real camera would not be placed there.
        drop = (rng.random(len(leaves)) > keep) | (np.linalg.norm(self._base_geom_pos[leaves] - eye, axis=1) < 0.12)
        m.geom_pos[leaves[drop]] = HIDDEN_POS
        el = math.radians(rng.uniform(*rnd.sun_elevation_deg))
        az = rng.uniform(0, 2 * math.pi)
        m.light_dir[self._sun] = -np.array([math.cos(az) * math.cos(el), math.sin(az) * math.cos(el), math.sin(el)])
        warm = rng.uniform(-0.06, 0.06)
        m.light_diffuse[self._sun] = rng.uniform(*rnd.sun_intensity) * np.array([1 + warm, 1.0, 1 - warm])
        amb = rng.uniform(*rnd.ambient)
        m.vis.headlight.ambient[:] = amb
        m.vis.headlight.diffuse[:] = rng.uniform(0.1, 0.4)
        mats = self._peel_mats
        m.mat_rgba[mats, :3] = np.clip(self._base_mat_rgba[mats, :3] * rng.uniform(0.93, 1.07, (len(mats), 3)), 0, 1)
        # The draws above keep the generator's stream as before; the domain factors draw from their own.
        streams = FactorStreams(rng)
        tinted = m.mat_rgba.copy()
        drawn = randomise_scene(
            rnd.domain,
            m,
            replace(self._dr_handles, base_mat_rgba=tinted),
            streams,
            eye,
            t_wc[:3, 2],
            m.light_dir[self._sun].copy(),
            m.light_diffuse[self._sun].copy(),
        )
        if drawn["textures"]:
            self.renderer.upload_textures(drawn["textures"])
        return streams

    def _choose_targets(self, views: list[FruitView], rng: np.random.Generator) -> dict[int, OcclusionLevel]:
        h, w = self.intrinsics.height, self.intrinsics.width
        candidates = [
            v.index
            for v in views
            if v.amodal is not None
            and v.amodal_px >= 400
            and 0 <= v.amodal.ellipse.centre[0] < w
            and 0 <= v.amodal.ellipse.centre[1] < h
        ]
        rng.shuffle(candidates)
        n = int(rng.integers(self.rnd.targets_per_view[0], self.rnd.targets_per_view[1] + 1))
        p = np.asarray(self.rnd.target_level_weights, dtype=float)
        levels = rng.choice(4, size=len(candidates), p=p / p.sum()) + 1
        return {i: OcclusionLevel(int(lv)) for i, lv in zip(candidates[:n], levels[:n], strict=True)}

    def render_view(self, rng: np.random.Generator, forced_level: OcclusionLevel | None = None) -> RenderedView:
        """A random view; ``forced_level`` requests that class for the fruit nearest the image centre."""
        self._reset()
        t_wc = self._sample_camera(rng)
        self._set_camera(t_wc)
        streams = self._randomise_appearance(rng, t_wc)
        self._mj.mj_forward(self.model, self.data)
        views = self.meter.measure(self.data, t_wc)
        targets = self._choose_targets(views, rng)
        if forced_level is not None:
            centre = np.array([self.intrinsics.cx, self.intrinsics.cy])
            in_view = [(v, v.amodal) for v in views if v.amodal is not None and v.amodal_px >= 400]
            if in_view:
                main, _ = min(in_view, key=lambda va: float(np.linalg.norm(va[1].ellipse.centre - centre)))
                targets[main.index] = forced_level
        if targets:
            views = self.controller.control(
                self.data, targets, t_wc, rng, max_iterations=self.max_iterations, views=views
            )
        rgb, _ = self.renderer.render_rgb_depth(self.data, with_depth=False)
        rgb = postprocess_image(self.rnd.domain, rgb, streams)
        return RenderedView(rgb=rgb, fruits=views, t_world_camera=t_wc, targets=targets)
