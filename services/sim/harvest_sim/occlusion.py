"""Occlusion measurement and control: amodal masks from geometry, visible masks from the segmentation render,
and leaf placement between the camera and a fruit until a requested occlusion class is reached.

Occlusion ratio (paper, Section III-A): 1 - visible pixels / amodal pixels, both inside the image. Classes:
the levels and their thresholds are :mod:`harvest_core.occlusion`.

Control loop (measured by rendering, planned by geometry): render the segmentation once, then for each target
fruit either remove the leaves covering it (ratio too high) or pick a leaf from the occluder pool and place it
a few centimetres in front of the fruit, choosing mesh, image offset and spin so that the *predicted*
coverage (the projected leaf outline over the currently visible pixels) is closest to a goal ratio drawn
inside the class range. Re-render and repeat until the measured ratio is in range.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from harvest_core.occlusion import (  # noqa: F401  (re-exported)
    ZERO_TOLERANCE,
    OcclusionLevel,
    level_bounds,
    occlusion_level,
)
from harvest_core.transforms import quat_wxyz_from_matrix as quat_from_matrix
from harvest_sim.camera import AmodalProjection, EllipsoidNotInFront, Intrinsics, project_ellipsoid
from harvest_sim.tree import frame_from_normal

log = logging.getLogger(__name__)


# Goal ratios are drawn from inside each class so that small render/plan mismatches stay in class.
_GOAL_RANGES = {
    OcclusionLevel.ZERO: (0.0, 0.0),
    OcclusionLevel.LOW: (0.06, 0.16),
    OcclusionLevel.MEDIUM: (0.27, 0.44),
    OcclusionLevel.HIGH: (0.58, 0.78),
}


@dataclass
class FruitView:
    """One fruit in one camera view."""

    index: int
    amodal: AmodalProjection | None  # None when the fruit is behind the camera / outside the image
    visible: np.ndarray | None  # bool HxW, subset of amodal.mask
    depth_m: float  # centre depth along the optical axis

    @property
    def amodal_px(self) -> int:
        return 0 if self.amodal is None else self.amodal.area_px

    @property
    def visible_px(self) -> int:
        return 0 if self.visible is None else int(self.visible.sum())

    @property
    def ratio(self) -> float:
        """Occlusion ratio, -1 when the fruit is not in view."""
        a = self.amodal_px
        return -1.0 if a == 0 else 1.0 - self.visible_px / a


@dataclass(frozen=True)
class FruitHandle:
    """Model indices of one fruit: the ellipsoid geom and the geoms that count as its own surface."""

    index: int
    geom_id: int
    own_geom_ids: tuple[int, ...]


class ViewMeter:
    """Amodal + visible masks of fruits for the renderer's camera in the current MuJoCo state."""

    def __init__(self, model, renderer, intrinsics: Intrinsics, fruits: list[FruitHandle]) -> None:
        self.model = model
        self.renderer = renderer
        self.intrinsics = intrinsics
        self.fruits = fruits
        self.last_segmentation: np.ndarray | None = None

    def fruit_pose(self, data, handle: FruitHandle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        g = handle.geom_id
        return (data.geom_xpos[g].copy(), data.geom_xmat[g].reshape(3, 3).copy(), self.model.geom_size[g].copy())

    def amodal(self, data, t_camera_world: np.ndarray, handle: FruitHandle) -> tuple[AmodalProjection | None, float]:
        centre, rot, radii = self.fruit_pose(data, handle)
        depth = float((t_camera_world[:3, :3] @ centre + t_camera_world[:3, 3])[2])
        try:
            proj = project_ellipsoid(t_camera_world, centre, rot, radii, self.intrinsics)
        except EllipsoidNotInFront:
            return None, depth
        return (proj if proj.area_px > 0 else None), depth

    def measure(self, data, t_world_camera: np.ndarray) -> list[FruitView]:
        """Render the segmentation once and return every fruit's view (the camera pose must match the model)."""
        t_camera_world = np.linalg.inv(t_world_camera)
        seg = self.renderer.render_segmentation(data)
        self.last_segmentation = seg
        views = []
        for h in self.fruits:
            proj, depth = self.amodal(data, t_camera_world, h)
            if proj is None:
                views.append(FruitView(h.index, None, None, depth))
                continue
            own = np.isin(seg, h.own_geom_ids)
            views.append(FruitView(h.index, proj, own & proj.mask, depth))
        return views


@dataclass(frozen=True)
class LeafShape:
    """Compiled vertices of a leaf mesh (geom frame) and the rotation from canonical leaf axes to it."""

    vertices: np.ndarray  # (V, 3) in the geom frame
    canonical_to_geom: np.ndarray  # 3x3: columns = length, width, normal axes in the geom frame

    @classmethod
    def from_model(cls, model, mesh_id: int) -> LeafShape:
        adr, n = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
        v = model.mesh_vert[adr : adr + n].astype(float)
        centred = v - v.mean(axis=0)
        _, _, vt = np.linalg.svd(centred, full_matrices=False)
        axes = vt.T  # columns by decreasing spread: length, width, normal
        if np.linalg.det(axes) < 0:
            axes[:, 2] *= -1
        return cls(vertices=v, canonical_to_geom=axes)


@dataclass(frozen=True)
class Placement:
    geom_id: int
    pos: np.ndarray
    quat: np.ndarray
    predicted_ratio: float


class OcclusionController:
    """Moves canopy/pool leaves so that chosen fruits reach requested occlusion classes.

    ``removable_geom_ids``: leaves that may be hidden when a fruit is too occluded (canopy and pool leaves).
    ``pool_geom_ids``: leaves that may be placed in front of fruits. Both are visual-only geoms on static
    bodies, so moving them means writing ``model.geom_pos/geom_quat`` and re-running kinematics.
    """

    def __init__(
        self,
        model,
        meter: ViewMeter,
        removable_geom_ids: list[int],
        pool_geom_ids: list[int],
        hidden_pos: tuple[float, float, float],
        zero_tolerance: float = ZERO_TOLERANCE,
        min_camera_distance_m: float = 0.08,
    ) -> None:
        import mujoco

        self._mj = mujoco
        self.model = model
        self.meter = meter
        self.removable = set(removable_geom_ids) | set(pool_geom_ids)
        self.pool = list(pool_geom_ids)
        self.hidden_pos = np.asarray(hidden_pos, dtype=float)
        self.zero_tolerance = zero_tolerance
        self.min_camera_distance_m = min_camera_distance_m
        self._shapes = {g: LeafShape.from_model(model, int(model.geom_dataid[g])) for g in self.pool}
        self._placed: set[int] = set()

    # --- pool bookkeeping -------------------------------------------------------------------------------
    def free_pool(self) -> list[int]:
        return [g for g in self.pool if g not in self._placed]

    def reset_pool(self) -> None:
        """Forget placements (the caller restored the geoms' base poses)."""
        self._placed.clear()

    def hide(self, geom_id: int) -> None:
        self.model.geom_pos[geom_id] = self.hidden_pos
        self._placed.discard(geom_id)

    def _refresh(self, data) -> None:
        self._mj.mj_kinematics(self.model, data)

    # --- planning ---------------------------------------------------------------------------------------
    def _leaf_polygon_px(
        self, shape: LeafShape, pos: np.ndarray, rot: np.ndarray, t_camera_world: np.ndarray
    ) -> np.ndarray | None:
        p_world = pos + shape.vertices @ rot.T
        p_cam = p_world @ t_camera_world[:3, :3].T + t_camera_world[:3, 3]
        if np.any(p_cam[:, 2] < 0.02):
            return None
        uv = self.meter.intrinsics.project(p_cam)
        return cv2.convexHull(np.round(uv * 4).astype(np.int32))  # 2 bits of sub-pixel precision

    def plan_leaf(
        self, view: FruitView, goal_ratio: float, t_world_camera: np.ndarray, geom_id: int, rng: np.random.Generator
    ) -> Placement | None:
        """Best pose for pool leaf ``geom_id`` in front of ``view``'s fruit to approach ``goal_ratio``."""
        assert view.amodal is not None and view.visible is not None
        intr = self.meter.intrinsics
        t_camera_world = np.linalg.inv(t_world_camera)
        shape = self._shapes[geom_id]
        amodal_px = view.amodal_px
        u0, v0, u1, v1 = view.amodal.bbox
        x0, y0 = max(int(math.floor(u0)) - 1, 0), max(int(math.floor(v0)) - 1, 0)
        x1, y1 = min(int(math.ceil(u1)) + 2, intr.width), min(int(math.ceil(v1)) + 2, intr.height)
        vis = view.visible[y0:y1, x0:x1].astype(np.uint8)
        vis_px = int(vis.sum())
        centre_px = view.amodal.ellipse.centre
        radius_px = float(np.mean(view.amodal.ellipse.semi_axes))
        radius_m = float(np.max(self.model.geom_size[self.meter.fruits[view.index].geom_id]))
        z_front = view.depth_m - radius_m
        max_delta = min(0.10, 0.6 * (z_front - self.min_camera_distance_m))
        if max_delta < 0.012:
            return None
        best: Placement | None = None
        best_err = math.inf
        canvas = np.zeros_like(vis)
        r_cw = t_world_camera[:3, :3]
        for _ in range(48):
            theta = rng.uniform(0.0, 2.0 * math.pi)
            offset = rng.uniform(-0.3, 1.7) * radius_px
            delta = rng.uniform(0.012, max_delta)
            z_leaf = z_front - delta
            uv = centre_px + offset * np.array([math.cos(theta), math.sin(theta)])
            p_cam = np.array([(uv[0] - intr.cx) / intr.fx * z_leaf, (uv[1] - intr.cy) / intr.fy * z_leaf, z_leaf])
            pos = r_cw @ p_cam + t_world_camera[:3, 3]
            # Leaf normal towards the camera with up to ~40 deg tilt; long axis along or across the offset.
            normal_cam = np.array([rng.normal(scale=0.35), rng.normal(scale=0.35), -1.0])
            spin = theta + (0.0 if rng.random() < 0.5 else math.pi / 2) + rng.normal(scale=0.3)
            rot_canon = r_cw @ frame_from_normal(normal_cam, spin)
            rot = rot_canon @ shape.canonical_to_geom.T
            poly = self._leaf_polygon_px(shape, pos, rot, t_camera_world)
            if poly is None:
                continue
            canvas[:] = 0
            cv2.fillConvexPoly(
                canvas, poly - np.array([x0 * 4, y0 * 4], dtype=np.int32), 1, lineType=cv2.LINE_8, shift=2
            )
            covered = int((canvas & vis).sum())
            pred = 1.0 - (vis_px - covered) / amodal_px
            err = abs(pred - goal_ratio)
            if err < best_err:
                best_err = err
                best = Placement(geom_id, pos, quat_from_matrix(rot), pred)
        return best

    def apply(self, placement: Placement) -> None:
        self._placed.add(placement.geom_id)
        self.model.geom_pos[placement.geom_id] = placement.pos
        self.model.geom_quat[placement.geom_id] = placement.quat

    def occluders_of(self, view: FruitView) -> dict[int, int]:
        """Removable geoms covering the fruit's amodal region -> pixel count (from the last segmentation)."""
        seg = self.meter.last_segmentation
        assert seg is not None and view.amodal is not None
        ids, counts = np.unique(seg[view.amodal.mask], return_counts=True)
        return {int(i): int(c) for i, c in zip(ids, counts, strict=True) if int(i) in self.removable}

    # --- the loop ---------------------------------------------------------------------------------------
    def step_towards(
        self, data, view: FruitView, level: OcclusionLevel, t_world_camera: np.ndarray, rng: np.random.Generator
    ) -> bool:
        """One correction for one fruit; returns False when nothing more can be done."""
        lo, hi = level_bounds(level, self.zero_tolerance)
        ratio = view.ratio
        if ratio > hi:
            occ = self.occluders_of(view)
            if not occ:
                return False
            # Remove the biggest occluder, unless the remaining excess is small and a smaller one suffices.
            excess_px = (ratio - (lo + hi) / 2 if level != OcclusionLevel.ZERO else ratio) * view.amodal_px
            gid = (
                min(occ, key=lambda g: abs(occ[g] - excess_px))
                if level != OcclusionLevel.ZERO
                else max(occ, key=lambda g: occ[g])
            )
            self.hide(gid)
            return True
        if ratio <= lo:
            free = self.free_pool()
            if not free:
                log.debug("occluder pool exhausted")
                return False
            goal = rng.uniform(*_GOAL_RANGES[level])
            placement = self.plan_leaf(view, goal, t_world_camera, free[int(rng.integers(len(free)))], rng)
            if placement is None:
                return False
            self.apply(placement)
            return True
        return False

    def control(
        self,
        data,
        targets: dict[int, OcclusionLevel],
        t_world_camera: np.ndarray,
        rng: np.random.Generator,
        max_iterations: int = 12,
        views: list[FruitView] | None = None,
    ) -> list[FruitView]:
        """Drive each target fruit into its class; returns every fruit's view after the last render.

        ``views``: a measurement of the current state, when the caller already has one (saves a render).
        """
        if views is None:
            views = self.meter.measure(data, t_world_camera)
        for _ in range(max_iterations):
            pending = [
                i
                for i, lvl in targets.items()
                if views[i].amodal is not None and not self.in_class(views[i].ratio, lvl)
            ]
            if not pending:
                break
            progressed = False
            for i in pending:
                progressed |= self.step_towards(data, views[i], targets[i], t_world_camera, rng)
            if not progressed:
                break
            self._refresh(data)
            views = self.meter.measure(data, t_world_camera)
        return views

    def in_class(self, ratio: float, level: OcclusionLevel) -> bool:
        lo, hi = level_bounds(level, self.zero_tolerance)
        return lo < ratio <= hi
