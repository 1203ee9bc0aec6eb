"""Both depth strategies on analytic spheres, with leaves in front, noise and holes."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_localiser.config import LocalisationConfig
from harvest_localiser.depth import estimate_depth, fit_cone
from harvest_localiser.errors import NO_DEPTH, Rejected
from harvest_localiser.picking import picking_pixel_crop

from .synthetic import CAM, sphere_scene

CFG = LocalisationConfig()


def run(scene, strategy: str, cfg: LocalisationConfig = CFG):
    m = scene.crop()
    pick = picking_pixel_crop(m.crop, m.x0, m.y0, (m.width, m.height))
    return estimate_depth(scene.depth_mm, m, pick, CAM, cfg, strategy)


def mm(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) * 1000.0)


def test_cone_fit_recovers_the_fruit_direction_and_angular_radius() -> None:
    s = sphere_scene(centre=(0.2, 0.12, 0.55), radius=0.04)
    axis, alpha = fit_cone(s.crop(), CAM)
    assert np.degrees(np.arccos(axis @ s.centre / np.linalg.norm(s.centre))) < 0.02
    assert alpha == pytest.approx(np.arcsin(0.04 / np.linalg.norm(s.centre)), rel=0.01)


def test_unoccluded_paper_gives_the_front_surface_and_robust_the_centre() -> None:
    s = sphere_scene(noise_mm=1.0)
    paper, robust = run(s, "paper"), run(s, "robust")
    assert mm(paper.front_camera, s.front) < 2.0
    assert mm(robust.centre_camera, s.centre) < 2.0
    assert robust.radius_m == pytest.approx(s.radius, abs=0.001)
    assert robust.occlusion_estimate < 0.02


def test_a_leaf_over_the_picking_pixel_fools_the_paper_strategy_but_not_the_robust_one() -> None:
    s = sphere_scene(leaf_z=0.36, leaf_cover_u=362, noise_mm=1.0)  # ~75 % hidden, picking pixel on the leaf
    paper, robust = run(s, "paper"), run(s, "robust")
    assert paper.depth_m == pytest.approx(0.36, abs=0.003)  # the leaf
    assert mm(paper.front_camera, s.front) > 40.0
    assert mm(robust.centre_camera, s.centre) < 3.0
    true_occlusion = 1.0 - s.visible.sum() / s.amodal.sum()
    assert robust.occlusion_estimate == pytest.approx(true_occlusion, abs=0.08)


def test_clipped_fruit_at_the_image_border_keeps_its_centre() -> None:
    s = sphere_scene(centre=(-0.33, 0.0, 0.5), radius=0.04)  # centre beyond the left border
    assert s.amodal[:, 0].any()
    assert mm(run(s, "robust").centre_camera, s.centre) < 3.0


def test_depth_holes_are_survived() -> None:
    s = sphere_scene(holes=0.5, noise_mm=1.0)
    m = s.crop()
    pick = picking_pixel_crop(m.crop, m.x0, m.y0, (m.width, m.height))
    u, v = int(round(pick.u)), int(round(pick.v))
    s.depth_mm[v - 3 : v + 4, u - 3 : u + 4] = 0  # a hole right at the picking pixel
    paper, robust = run(s, "paper"), run(s, "robust")
    assert paper.support < 1.0 and mm(paper.front_camera, s.front) < 3.0
    assert mm(robust.centre_camera, s.centre) < 3.0


def test_no_valid_depth_near_the_picking_pixel_is_rejected() -> None:
    s = sphere_scene()
    s.depth_mm[:] = 0
    for strategy in ("paper", "robust"):
        with pytest.raises(Rejected) as exc:
            run(s, strategy)
        assert exc.value.reason == NO_DEPTH


def test_depth_that_fits_no_fruit_size_is_rejected() -> None:
    s = sphere_scene()
    s.depth_mm[s.amodal] = 3000  # a flat far wall where the mask is: a 25 cm "fruit"
    with pytest.raises(Rejected) as exc:
        run(s, "robust", LocalisationConfig(max_depth_m=4.0))
    assert exc.value.reason == NO_DEPTH
