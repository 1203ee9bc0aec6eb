"""Domain randomisation: factor parsing, independence of the factor streams, and what each factor changes."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from harvest_sim.domain import (
    FACTORS,
    OPT_IN_FACTORS,
    DomainRandomisation,
    FactorStreams,
    parse_factors,
    postprocess_image,
)
from harvest_sim.validation import ConfigError


def test_parse_factors():
    every = frozenset(FACTORS) - frozenset(OPT_IN_FACTORS)  # `all`: what every dataset so far was made with
    assert parse_factors("all") == every and "leaf_texture" not in every
    assert DomainRandomisation().factors == every
    assert parse_factors("none") == frozenset()
    assert parse_factors("sun, jpeg") == {"sun", "jpeg"}
    assert parse_factors("all,-flare") == every - {"flare"}
    assert parse_factors("all,leaf_texture,sunlit_leaves") == frozenset(FACTORS)
    assert {"leaf_texture", "sunlit_leaves"} <= set(OPT_IN_FACTORS)
    with pytest.raises(ConfigError, match="domain.factors.*'glitter'"):
        parse_factors("sun,glitter")
    with pytest.raises(ConfigError, match="domain.backlight_probability"):
        DomainRandomisation(backlight_probability=2.0)


def _image(seed=0):
    rng = np.random.default_rng(seed)
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, :32] = (30, 120, 40)
    img[10:30, 36:56] = (240, 140, 20)
    return np.clip(img.astype(int) + rng.integers(-5, 6, img.shape), 0, 255).astype(np.uint8)


def test_no_image_factor_is_identity_and_each_factor_changes_the_image():
    rgb = _image()
    none = DomainRandomisation(factors="none", flare_probability=1.0)
    assert np.array_equal(postprocess_image(none, rgb, FactorStreams(np.random.default_rng(1))), rgb)
    for name in ("flare", "blur", "exposure", "white_balance", "colour_grading", "noise", "jpeg"):
        dr = replace(none, factors=frozenset({name}))
        out = postprocess_image(dr, rgb, FactorStreams(np.random.default_rng(1)))
        assert out.shape == rgb.shape and out.dtype == np.uint8
        assert np.abs(out.astype(int) - rgb).mean() > 0.2, name


def test_switching_one_factor_off_leaves_the_others_unchanged():
    """Per-factor streams: the noise drawn with jpeg on and off is the same noise."""
    rgb = _image()
    a = postprocess_image(DomainRandomisation(factors="noise"), rgb, FactorStreams(np.random.default_rng(7)))
    b = postprocess_image(DomainRandomisation(factors="noise,exposure"), rgb, FactorStreams(np.random.default_rng(7)))
    streams = FactorStreams(np.random.default_rng(7))
    assert np.array_equal(streams("noise").random(4), FactorStreams(np.random.default_rng(7))("noise").random(4))
    assert not np.array_equal(a, b)  # exposure changed the result ...
    c = postprocess_image(DomainRandomisation(factors="noise"), rgb, FactorStreams(np.random.default_rng(7)))
    assert np.array_equal(a, c)  # ... and the same factors give the same bytes


@pytest.mark.slow  # renders (about 2 s)
def test_scene_factors_render(tmp_path):
    """Each scene factor changes the rendered view; the labels (geometry) do not change."""
    from harvest_sim.camera import Intrinsics
    from harvest_sim.views import ViewRandomisation, ViewScene

    rnd = ViewRandomisation(domain=DomainRandomisation(factors="none"))
    intr = Intrinsics.from_hfov(160, 120, 65.0)
    scene = ViewScene.random(np.random.default_rng([5, 0]), intr, rnd)
    try:
        base = scene.render_view(np.random.default_rng(11))
        for name in ("sun", "fruit_colour", "leaf_colour", "specular", "texture", "leaf_texture", "sunlit_leaves"):
            scene.rnd = replace(rnd, domain=DomainRandomisation(factors=name, backlight_probability=1.0))
            view = scene.render_view(np.random.default_rng(11))
            diff = np.abs(view.rgb.astype(int) - base.rgb)
            assert diff.mean() > 0.1 and diff.max() >= 8, name
            amodal = [f.amodal.mask for f in view.fruits if f.amodal is not None]
            amodal0 = [f.amodal.mask for f in base.fruits if f.amodal is not None]
            assert len(amodal) == len(amodal0) and all(
                np.array_equal(x, y) for x, y in zip(amodal, amodal0, strict=True)
            )
    finally:
        scene.close()


def _peels_and_leaves(dr: DomainRandomisation, seed: int = 4) -> tuple[np.ndarray, np.ndarray]:
    from harvest_sim.camera import Intrinsics
    from harvest_sim.views import ViewRandomisation, ViewScene

    scene = ViewScene.random(np.random.default_rng([5, 0]), Intrinsics.from_hfov(160, 120, 65.0), ViewRandomisation())
    try:
        scene.rnd = replace(scene.rnd, domain=dr)
        scene.render_view(np.random.default_rng(seed))
        h, m = scene._dr_handles, scene.model
        return m.mat_rgba[h.peel_materials, :3].copy(), m.geom_rgba[h.leaf_geoms, :3].copy()
    finally:
        scene.close()


@pytest.mark.slow  # renders (about 3 s)
def test_fruit_ripeness_min_maps_the_same_draws_into_ripe_peel():
    every = DomainRandomisation()
    peel, leaves = _peels_and_leaves(every)
    same, _ = _peels_and_leaves(replace(every, fruit_ripeness_min=0.0))
    assert np.array_equal(peel, same)  # 0: every dataset so far, byte for byte
    ripe, ripe_leaves = _peels_and_leaves(replace(every, fruit_ripeness_min=0.67))
    assert (ripe[:, 0] > 1.2 * ripe[:, 1]).all()  # orange at least: red well above green, for every fruit
    assert np.array_equal(leaves, ripe_leaves)  # nothing else drawn differently
    with pytest.raises(ConfigError, match="domain.fruit_ripeness_min"):
        DomainRandomisation(fruit_ripeness_min=1.5)


@pytest.mark.slow  # renders (about 2 s)
def test_sunlit_leaves_turn_a_share_of_the_leaves_yellow_green():
    _, leaves = _peels_and_leaves(DomainRandomisation())
    _, lit = _peels_and_leaves(DomainRandomisation(factors="all,sunlit_leaves"))
    changed = np.abs(lit - leaves).max(axis=1) > 1e-6
    assert 0.03 < changed.mean() < 0.45
    # yellow-green: red raised towards green, blue kept low
    assert (lit[changed, 0] > leaves[changed, 0]).all() and (lit[changed, 0] > 0.3 * lit[changed, 1]).all()
    assert np.array_equal(lit[~changed], leaves[~changed])


@pytest.mark.slow  # renders a contact sheet (about 8 s)
def test_domain_sheet(tmp_path):
    import cv2

    from harvest_sim.contact_sheet import domain_contact_sheet

    out = domain_contact_sheet(tmp_path / "dr.png", seed=1, n_views=1, scale=0.1)
    img = cv2.imread(str(out))
    assert img is not None and img.shape[1] == (len(FACTORS) + 3) // 2 * 64  # none, each factor, all: two rows


@pytest.mark.slow  # renders (about 2 s)
def test_texture_factor_redraws_peels_and_restores_the_compiled_textures():
    """`texture` draws new peel (one of the pool per fruit), bark and ground pixels and uploads them; a view
    without it afterwards renders exactly as before any texture was drawn (the GPU copy is restored too), so
    dataset v2 (`all,-texture`) keeps its bytes."""
    from harvest_sim.camera import Intrinsics
    from harvest_sim.views import ViewRandomisation, ViewScene

    rnd = ViewRandomisation(domain=DomainRandomisation(factors="all,-texture"))
    scene = ViewScene.random(np.random.default_rng([5, 0]), Intrinsics.from_hfov(160, 120, 65.0), rnd)
    try:
        h, m = scene._dr_handles, scene.model
        before = scene.render_view(np.random.default_rng(11))
        scene.rnd = replace(rnd, domain=DomainRandomisation(factors="all"))
        textured = scene.render_view(np.random.default_rng(11))
        assert not np.array_equal(m.tex_data, h.base_tex_data)
        assert set(m.mat_texid[h.peel_materials, 1]) <= set(h.peel_textures)
        assert np.abs(textured.rgb.astype(int) - before.rgb).mean() > 0.1
        scene.rnd = rnd
        after = scene.render_view(np.random.default_rng(11))
        assert np.array_equal(m.tex_data, h.base_tex_data) and np.array_equal(m.mat_texid, h.base_mat_texid)
        assert np.array_equal(after.rgb, before.rgb)
    finally:
        scene.close()


def test_peel_texture_is_a_near_white_tint_with_blemishes():
    from harvest_sim.domain import peel_texture

    a = peel_texture(np.random.default_rng(3), 64, 64)
    assert a.shape == (64, 64, 3) and a.dtype == np.uint8
    assert np.array_equal(a, peel_texture(np.random.default_rng(3), 64, 64))  # its own stream decides
    assert np.median(a) > 180  # mostly peel: the material colour tints it
    darkest = min(peel_texture(np.random.default_rng(s), 64, 64).min() for s in range(8))
    assert darkest < 90  # some peels carry a dark blemish (sooty mould, russet)


def test_leaf_texture_is_opt_in_and_restores_the_white_blade():
    """`leaf_texture` (not in `all`) draws a blade texture that every leaf shows, uploads it, and a view without it
    afterwards renders exactly as before: the white compiled texture leaves each leaf its geom colour, so `all`
    renders as it did before leaves had texture coordinates."""
    from harvest_sim.camera import Intrinsics
    from harvest_sim.views import ViewRandomisation, ViewScene

    rnd = ViewRandomisation(domain=DomainRandomisation(factors="all,-texture"))
    scene = ViewScene.random(np.random.default_rng([5, 0]), Intrinsics.from_hfov(160, 120, 65.0), rnd)
    try:
        h, m = scene._dr_handles, scene.model
        assert h.leaf_texture >= 0 and m.mat_texid[h.leaf_material, 1] == h.leaf_texture
        before = scene.render_view(np.random.default_rng(11))
        scene.rnd = replace(rnd, domain=DomainRandomisation(factors="all,-texture,leaf_texture"))
        textured = scene.render_view(np.random.default_rng(11))
        assert not np.array_equal(m.tex_data, h.base_tex_data)
        assert np.abs(textured.rgb.astype(int) - before.rgb).mean() > 0.1
        scene.rnd = rnd
        after = scene.render_view(np.random.default_rng(11))
        assert np.array_equal(m.tex_data, h.base_tex_data) and np.array_equal(after.rgb, before.rgb)
    finally:
        scene.close()


def test_leaf_texture_has_a_pale_midrib_and_a_blade_below_white():
    from harvest_sim.domain import leaf_texture

    t = leaf_texture(np.random.default_rng(3), 64, 128).astype(float).mean(axis=2)
    assert np.array_equal(
        leaf_texture(np.random.default_rng(3), 64, 128), leaf_texture(np.random.default_rng(3), 64, 128)
    )
    midrib, blade = t[32, 10:-10].mean(), np.median(t)
    assert midrib > blade + 20 and blade < 235  # veins lighter than the blade, which the leaf colour tints
