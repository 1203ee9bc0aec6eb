"""Amodal masks from geometry agree with renders, and occlusion control reaches the requested classes."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_sim.occlusion import OcclusionLevel, level_bounds


def _render_alone(scene, fruit: int) -> np.ndarray:
    """Segmentation of the fruit with every other geom moved out of sight: an independent amodal mask."""
    import mujoco

    m, d = scene.model, scene.data
    own = set(scene.fruit_handles[fruit].own_geom_ids)
    saved_rgba = m.geom_rgba.copy()
    saved_group = m.geom_group.copy()
    try:
        for g in range(m.ngeom):
            if g not in own:
                m.geom_group[g] = 5  # a group the renderer does not draw
        mujoco.mj_forward(m, d)
        seg = scene._renderer.render_segmentation(d)
    finally:
        m.geom_rgba[:] = saved_rgba
        m.geom_group[:] = saved_group
        mujoco.mj_forward(m, d)
    return np.isin(seg, list(own))


@pytest.fixture(scope="module")
def occluded_scene():
    from harvest_sim.scene import HarvestScene

    s = HarvestScene.from_seed(11, occlusion_levels=["zero", "medium", "high", "low"])
    yield s
    s.close()


def test_fully_visible_fruit_amodal_equals_visible(occluded_scene):
    gt = occluded_scene.ground_truth()
    f = gt.fruits[0]
    assert f.occlusion_level == OcclusionLevel.ZERO
    inter = np.logical_and(f.amodal_mask, f.visible_mask).sum()
    union = np.logical_or(f.amodal_mask, f.visible_mask).sum()
    assert inter / union >= 0.98


def test_geometric_amodal_mask_matches_render_without_occluders(occluded_scene):
    gt = occluded_scene.ground_truth()
    for f in gt.fruits:
        if f.amodal_mask is None:
            continue
        alone = _render_alone(occluded_scene, f.fruit_id)
        iou = np.logical_and(alone, f.amodal_mask).sum() / np.logical_or(alone, f.amodal_mask).sum()
        assert iou >= 0.97, f"fruit {f.fruit_id}: IoU {iou:.3f}"


def test_occluded_fruit_ratio_matches_scene_report(occluded_scene):
    gt = occluded_scene.ground_truth()
    for i in (1, 2, 3):
        f = gt.fruits[i]
        alone = _render_alone(occluded_scene, i)
        measured_visible_over_amodal = f.visible_mask.sum() / alone.sum()
        assert f.occlusion_ratio > 0.01
        assert abs(measured_visible_over_amodal - (1.0 - f.occlusion_ratio)) < 0.02


@pytest.mark.slow
def test_occlusion_control_lands_in_class():
    from harvest_sim.scene import HarvestScene

    levels = [OcclusionLevel.ZERO, OcclusionLevel.LOW, OcclusionLevel.MEDIUM, OcclusionLevel.HIGH]
    hits, total = 0, 0
    for seed in range(10):
        order = [levels[(k + seed) % 4] for k in range(4)]
        with HarvestScene.from_seed(100 + seed, occlusion_levels=order) as s:
            for i, v in enumerate(s.measure_view()[:4]):
                lo, hi = level_bounds(order[i])
                total += 1
                hits += int(v.amodal is not None and lo < v.ratio <= hi)
    assert hits / total >= 0.95, f"{hits}/{total} placements in class"


def test_level_parse_rejects_unknown():
    assert OcclusionLevel.parse("High") is OcclusionLevel.HIGH
    with pytest.raises(ValueError, match="unknown occlusion level"):
        OcclusionLevel.parse("severe")
