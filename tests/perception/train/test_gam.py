"""GAM follows the paper's eqs. (1)-(4)."""

from __future__ import annotations

import pytest
import torch

from harvest_perception.train.modules import GAM, ChannelAttention, SpatialAttention


@pytest.fixture
def x() -> torch.Tensor:
    return torch.randn(2, 32, 9, 11, generator=torch.Generator().manual_seed(0))


def test_output_shape_is_input_shape(x):
    assert GAM(32)(x).shape == x.shape


def test_attention_maps_are_in_unit_interval_with_expected_shapes(x):
    mc = ChannelAttention(32)(x)
    ms = SpatialAttention(7)(x)
    assert mc.shape == (2, 32, 1, 1) and ms.shape == (2, 1, 9, 11)
    for m in (mc, ms):
        assert float(m.min()) >= 0.0 and float(m.max()) <= 1.0


def test_channel_mlp_is_shared_two_layer_reduction_16():
    ca = ChannelAttention(64)
    convs = [m for m in ca.mlp if isinstance(m, torch.nn.Conv2d)]
    assert [tuple(c.weight.shape) for c in convs] == [(4, 64, 1, 1), (64, 4, 1, 1)]


def test_forward_is_eqs_1_to_4_plus_residual(x):
    gam = GAM(32).eval()
    with torch.no_grad():
        mlp = gam.channel_attention.mlp
        mc = torch.sigmoid(mlp(x.mean(dim=(2, 3), keepdim=True)) + mlp(x.amax(dim=(2, 3), keepdim=True)))  # eq. 3
        f2 = mc * x  # eq. 1
        d = torch.cat([f2.mean(dim=1, keepdim=True), f2.amax(dim=1, keepdim=True)], dim=1)
        ms = torch.sigmoid(gam.spatial_attention.conv(d))  # eq. 4
        f3 = ms * f2  # eq. 2
        torch.testing.assert_close(gam(x), x + f3)


def test_residual_path_passes_input_when_attention_closes(x):
    gam = GAM(32)
    with torch.no_grad():
        # A very negative bias-free 7x7 response drives M_S to 0: only the residual path is left.
        gam.spatial_attention.conv.weight.zero_()
        gam.spatial_attention.conv.weight[0, 0, 3, 3] = -1e4
        xp = x.abs() + 1.0  # positive inputs keep the mean map positive, so the response is very negative
        torch.testing.assert_close(gam(xp), xp)


def test_wrong_channel_count_is_reported():
    with pytest.raises(ValueError, match="32 channels"):
        GAM(32)(torch.zeros(1, 16, 4, 4))
