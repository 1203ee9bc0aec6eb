"""Exact ellipsoid projection (the amodal ground truth) and polygon clipping."""

from __future__ import annotations

import math

import numpy as np
import pytest

from harvest_sim.camera import (
    EllipsoidNotInFront,
    Intrinsics,
    clip_polygon_to_rect,
    ellipsoid_conic,
    look_at_optical,
    project_ellipsoid,
)
from harvest_sim.tree import frame_from_normal


def test_intrinsics_match_d415_like_fov():
    k = Intrinsics.from_hfov(640, 480, 65.0)
    assert k.hfov_deg == pytest.approx(65.0)
    assert k.fx == pytest.approx(k.fy)
    assert (k.cx, k.cy) == (319.5, 239.5)


def test_conic_outline_is_the_silhouette_of_sampled_surface_points():
    intr = Intrinsics.from_hfov(640, 480, 65.0)
    rng = np.random.default_rng(1)
    for _ in range(5):
        c = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), rng.uniform(0.3, 0.8)])
        r = frame_from_normal(rng.normal(size=3), rng.uniform(0, 6))
        radii = rng.uniform(0.02, 0.05, 3)
        conic, _ = ellipsoid_conic(c, r, radii, intr)
        # Surface points project inside or on the conic; the max over the surface touches it (value ~0).
        u, v = np.meshgrid(np.linspace(0, 2 * math.pi, 200), np.linspace(0, math.pi, 100))
        unit = np.stack([np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v)], -1).reshape(-1, 3)
        pts = (unit * radii) @ r.T + c
        uv1 = np.c_[intr.project(pts), np.ones(len(pts))]
        vals = np.einsum("ni,ij,nj->n", uv1, conic / np.abs(conic).max(), uv1)
        assert vals.max() <= 1e-9
        assert vals.max() > -1e-4 * abs(vals.min())  # the outline is reached


def test_projection_rejects_ellipsoid_behind_camera():
    intr = Intrinsics.from_hfov(640, 480, 65.0)
    with pytest.raises(EllipsoidNotInFront):
        ellipsoid_conic(np.array([0, 0, 0.02]), np.eye(3), np.array([0.04, 0.04, 0.04]), intr)


def test_border_fruit_polygon_is_clipped_to_image():
    intr = Intrinsics.from_hfov(640, 480, 65.0)
    t_wc = look_at_optical(np.zeros(3), np.array([0.0, 0.0, 1.0]), up=(0, -1, 0))
    # A fruit centred on the right image border.
    x = (639.5 - intr.cx) / intr.fx * 0.5
    proj = project_ellipsoid(np.linalg.inv(t_wc), t_wc[:3, :3] @ [x, 0, 0.5], np.eye(3), np.full(3, 0.04), intr)
    assert proj.polygon_px[:, 0].max() == pytest.approx(640.0)
    assert proj.mask[:, -1].any() and 0 < proj.area_px
    full_area = math.pi * (0.04 * intr.fx / 0.5) ** 2
    assert 0.4 < proj.area_px / full_area < 0.6


def test_clip_polygon_square():
    sq = np.array([[-1, -1], [2, -1], [2, 2], [-1, 2]], float)
    out = clip_polygon_to_rect(sq, 0, 0, 1, 1)
    assert out.min() == 0 and out.max() == 1 and len(out) == 4
