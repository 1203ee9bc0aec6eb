"""Every Table I YAML builds; the structure and size follow docs/model.md."""

from __future__ import annotations

import pytest
import torch

from harvest_perception.train.architectures import TABLE_I
from harvest_perception.train.complexity import model_complexity
from harvest_perception.train.loss import AsymmetricSegmentationLoss
from harvest_perception.train.model import GDASegmentationModel
from harvest_perception.train.modules import GAM

# docs/model.md: GDA with the deep-head reading Segment[nc, 64, 512] (64 mask coefficients, 128 proto channels at
# the n scale), fused, Ultralytics 8.4 counting.
GDA_TARGET_PARAMS = 3_027_471


@pytest.mark.parametrize("row", list(TABLE_I))
def test_every_table_i_yaml_builds_and_runs(row):
    model = GDASegmentationModel(TABLE_I[row].config, verbose=False).eval()
    with torch.no_grad():
        (y, proto), _ = model(torch.zeros(1, 3, 64, 64))
    head = model.model[-1]
    assert y.shape[1] == 4 + 1 + head.nm and proto.shape[1] == head.nm


def _layers(row: str):
    return list(GDASegmentationModel(TABLE_I[row].config, verbose=False).model)


def test_ablation_structure():
    b, gv1, gv2, gda = (_layers(r) for r in ("B", "G-v1", "G-v2", "GDA"))
    assert not any(isinstance(m, GAM) for m in b)
    assert [i for i, m in enumerate(gv1) if isinstance(m, GAM)] == [23]  # end of the neck, C2PSA kept
    assert type(gv1[10]).__name__ == "C2PSA"
    assert [i for i, m in enumerate(gv2) if isinstance(m, GAM)] == [10, 23]  # C2PSA replaced
    assert b[9].m.kernel_size == 5 and gda[9].m.kernel_size == 7  # SPPF
    assert (b[-1].nm, b[-1].npr) == (32, 64) and (gda[-1].nm, gda[-1].npr) == (64, 128)  # deep head
    assert gda[-1].f == [16, 19, 23]


def test_gda_params_within_two_percent_of_documented_target():
    params = model_complexity(GDASegmentationModel(TABLE_I["GDA"].config, verbose=False)).params
    assert abs(params - GDA_TARGET_PARAMS) / GDA_TARGET_PARAMS < 0.02


def test_only_gda_uses_the_asymmetric_loss():
    class Args:
        overlap_mask = True
        box, cls, dfl = 7.5, 0.5, 1.5

    for row in ("GD-v2", "GDA"):
        model = GDASegmentationModel(TABLE_I[row].config, verbose=False)
        model.args = Args()
        criterion = model.init_criterion()
        assert isinstance(criterion, AsymmetricSegmentationLoss) == (row == "GDA")
        if row == "GDA":
            assert (criterion.mask_loss.alpha_fn, criterion.mask_loss.alpha_fp) == (1.1, 0.9)
