"""The asymmetric mask BCE, eq. (6), weights foreground 1.1 and background 0.9."""

from __future__ import annotations

import math

import pytest
import torch

from harvest_perception.train.loss import AsymmetricSegmentationLoss, MaskLossConfig, asymmetric_bce_with_logits


def test_hand_computed_example():
    # p = sigmoid(logit): 0.5, 0.8, 0.2, 0.5 against y = 1, 1, 0, 0.
    logits = torch.tensor([0.0, math.log(4.0), math.log(0.25), 0.0])
    target = torch.tensor([1.0, 1.0, 0.0, 0.0])
    expected = torch.tensor(
        [
            -1.1 * math.log(0.5),  # false-negative side: foreground weighted 1.1
            -1.1 * math.log(0.8),
            -0.9 * math.log(1 - 0.2),  # false-positive side: background weighted 0.9
            -0.9 * math.log(1 - 0.5),
        ]
    )
    torch.testing.assert_close(asymmetric_bce_with_logits(logits, target, 1.1, 0.9), expected)


def test_reduces_to_plain_bce_with_unit_weights():
    logits = torch.randn(50, generator=torch.Generator().manual_seed(1))
    target = torch.rand(50, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(
        asymmetric_bce_with_logits(logits, target, 1.0, 1.0),
        torch.nn.functional.binary_cross_entropy_with_logits(logits, target, reduction="none"),
    )


def test_finite_for_large_logits():
    out = asymmetric_bce_with_logits(torch.tensor([1e4, -1e4]), torch.tensor([0.0, 1.0]))
    assert torch.isfinite(out).all()
    torch.testing.assert_close(out, torch.tensor([0.9e4, 1.1e4]))


def test_single_mask_loss_uses_the_asymmetric_weights():
    loss = AsymmetricSegmentationLoss.__new__(AsymmetricSegmentationLoss)  # only single_mask_loss is exercised
    loss.mask_loss = MaskLossConfig(alpha_fn=1.1, alpha_fp=0.9)
    gt = torch.zeros(1, 4, 4)
    gt[0, :2] = 1.0  # top half foreground
    proto = torch.zeros(1, 4, 4)  # all logits 0 -> p = 0.5 everywhere
    pred = torch.ones(1, 1)
    xyxy = torch.tensor([[0.0, 0.0, 4.0, 4.0]])
    area = torch.tensor([1.0])
    value = loss.single_mask_loss(gt, pred, proto, xyxy, area)
    assert float(value) == pytest.approx(math.log(2) * (8 * 1.1 + 8 * 0.9) / 16)


@pytest.mark.parametrize("section", [{"alpha_fn": -1}, {"alpha_fn": 1.1, "gamma": 2}, [1.1, 0.9]])
def test_bad_mask_loss_section_names_the_field(section):
    with pytest.raises((ValueError, TypeError), match="mask_loss"):
        MaskLossConfig.from_yaml(section)
