"""D415-like depth noise: error grows with depth squared, holes at edges, grazing angles and out of range."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_sim.camera import Intrinsics
from harvest_sim.depth import DepthNoiseConfig, apply_depth_noise
from harvest_sim.validation import ConfigError

INTR = Intrinsics.from_hfov(640, 480, 65.0)


@pytest.mark.parametrize("z", [0.5, 1.0, 2.0])
def test_noise_grows_with_square_of_depth(z):
    cfg = DepthNoiseConfig(dropout_fraction=0.0)
    out = apply_depth_noise(np.full((480, 640), z, np.float32), INTR, cfg, np.random.default_rng(0))
    valid = out > 0
    err = out[valid].astype(float) / 1000.0 - z
    expected = cfg.sigma_m(z, INTR.fx)
    assert valid.mean() > 0.99
    assert np.std(err) == pytest.approx(np.sqrt(expected**2 + (0.001**2) / 12), rel=0.25)


def test_holes_at_discontinuities_grazing_and_range():
    depth = np.full((480, 640), 1.0, np.float32)
    depth[:, 320:] = 0.6  # a step edge
    depth[:50] = np.inf  # sky
    depth[400:, :100] = 0.1  # too close
    # A plane seen at ~85 deg: depth rises steeply along the rows.
    rows = np.arange(200, 260)[:, None]
    depth[200:260, :200] = 1.0 + (rows - 200) * 0.05
    out = apply_depth_noise(depth, INTR, DepthNoiseConfig(dropout_fraction=0.0), np.random.default_rng(0))
    assert (out[:50] == 0).all() and (out[400:, :100] == 0).all()
    assert (out[100:190, 318:322] == 0).any(axis=1).all()  # edge band
    assert (out[205:255, 20:180] == 0).mean() > 0.9  # grazing
    assert (out[100:190, 100:300] > 0).mean() > 0.99


def test_disabled_noise_is_exact_millimetres():
    out = apply_depth_noise(
        np.full((4, 4), 0.7234, np.float32),
        INTR.scaled_crop(0, 0, 4, 4),
        DepthNoiseConfig(enabled=False),
        np.random.default_rng(0),
    )
    assert out.dtype == np.uint16 and (out == 723).all()


def test_bad_config_names_field():
    with pytest.raises(ConfigError, match="depth_noise.baseline_m"):
        DepthNoiseConfig(baseline_m=0.0)
