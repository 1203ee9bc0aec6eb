"""The evaluation's geometry, matching and summaries; the model-mask path with a segmenter double."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from harvest_bringup.localiser_eval import (
    EvalConfig,
    Record,
    front_surface,
    level_of,
    markdown_table,
    match_instances,
    summarise,
)

REPO = Path(__file__).resolve().parents[2]


def test_front_surface_of_a_rotated_ellipsoid() -> None:
    centre = np.array([0.6, 0.0, 0.6])
    eye = np.array([0.3, 0.0, 0.6])
    # radii (0.04, 0.04, 0.03) rotated 90 deg about y: the short axis now points along x, towards the eye
    q = np.array([0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4)])
    assert front_surface(centre, q, np.array([0.04, 0.04, 0.03]), eye) == pytest.approx([0.57, 0.0, 0.6])
    assert front_surface(centre, np.array([0, 0, 0, 1.0]), np.array([0.04, 0.04, 0.03]), eye) == pytest.approx(
        [0.56, 0.0, 0.6]
    )


def test_levels_follow_the_sim_classes() -> None:
    assert [level_of(r) for r in (0.0, 0.01, 0.02, 0.2, 0.21, 0.5, 0.51)] == [
        "zero", "zero", "low", "low", "medium", "medium", "high"
    ]  # fmt: skip


def test_matching_is_one_to_one_by_iou_and_needs_the_threshold() -> None:
    a = np.zeros((10, 10), bool)
    a[2:6, 2:6] = True
    b = np.zeros((10, 10), bool)
    b[5:9, 5:9] = True
    shifted = np.roll(a, 1, axis=1)  # IoU 12/20 with a
    tiny = np.zeros((10, 10), bool)
    tiny[2, 2] = True
    m = match_instances([tiny, shifted, a], [a, b], 0.5)
    assert m == {0: (2, 1.0)}  # a goes to the exact mask, not the shifted one; b has no match; tiny is below the IoU


def test_summary_counts_rejects_and_misses_as_failures() -> None:
    recs = [
        Record(0, 0, "high", 0.6, "model", "robust", "ok", 3.0, 30.0),
        Record(0, 1, "high", 0.7, "model", "robust", "no_depth"),
        Record(0, 2, "high", 0.8, "model", "robust", "missed"),
    ]
    [s, _] = [x for x in summarise(recs) if x.strategy == "robust"]
    assert (s.n, s.n_ok, s.centre_median_mm, s.within_20mm) == (3, 1, 3.0, pytest.approx(1 / 3))
    assert s.rejects == {"no_depth": 1, "missed": 1}
    assert "no_depth: 1" in markdown_table(summarise(recs), "model")


@dataclass
class _Instance:
    mask_full: np.ndarray
    score: float

    def full_mask(self, height: int, width: int) -> np.ndarray:
        return self.mask_full


class TruthSegmenter:
    """A segmenter double: returns the scene's true amodal masks dilated by one pixel, drops the last fruit."""

    def __init__(self) -> None:
        self.masks: list[np.ndarray] = []

    def segment(self, rgb: np.ndarray, input_size: int | None = None) -> list[_Instance]:
        import cv2

        return [_Instance(cv2.dilate(m.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool), 0.9)
                for m in self.masks[:-1]]  # fmt: skip


@pytest.mark.slow
def test_model_masks_are_matched_localised_and_misses_counted(kinematics, monkeypatch) -> None:
    pytest.importorskip("harvest_sim.scene")
    from harvest_bringup import localiser_eval as evaluation
    from harvest_localiser.config import LocalisationConfig
    from harvest_sim.scene import HarvestScene

    seg = TruthSegmenter()
    real_gt = HarvestScene.ground_truth

    def ground_truth(self, include_masks: bool = True):
        gt = real_gt(self, include_masks)
        seg.masks = [f.amodal_mask for f in gt.fruits if f.amodal_mask is not None and f.amodal_mask.sum() >= 200]
        return gt

    monkeypatch.setattr(HarvestScene, "ground_truth", ground_truth)
    # The double reads the truth when the scene computes it, i.e. before segment() is called.
    recs = evaluation.evaluate_scene(1000, EvalConfig(scenes=1), LocalisationConfig(), kinematics, seg)
    model = [r for r in recs if r.source == "model"]
    truth = [r for r in recs if r.source == "ground_truth"]
    assert len(model) == len(truth) > 0
    assert sum(r.status == "missed" for r in model) == 2  # one fruit, both strategies
    ok = [r for r in model if r.status == "ok" and r.strategy == "robust"]
    assert ok and all(r.mask_iou > 0.8 for r in ok)
    assert np.median([r.err_centre_mm for r in ok]) < 10.0


@pytest.mark.slow
def test_the_packaged_model_runs_through_the_evaluation(kinematics) -> None:
    pytest.importorskip("harvest_sim.scene")
    segment = pytest.importorskip("harvest_perception.segment")
    path = REPO / "services/perception/harvest_perception/models/gda-yolo11n.onnx"  # committed: no other test's files
    from harvest_bringup import localiser_eval as evaluation
    from harvest_localiser.config import LocalisationConfig

    recs = evaluation.evaluate_scene(
        1000, EvalConfig(scenes=1, model=str(path)), LocalisationConfig(), kinematics, segment.Segmenter(path)
    )
    model = [r for r in recs if r.source == "model"]
    truth = [r for r in recs if r.source == "ground_truth"]
    assert [(r.fruit, r.strategy) for r in model] == [(r.fruit, r.strategy) for r in truth] != []
    assert {r.status for r in model} <= {"ok", "missed"}  # in this scene every matched fruit is localised
    matched = [r for r in model if r.status == "ok"]
    assert matched and all(r.mask_iou >= 0.5 for r in matched)
    assert all(math.isnan(r.mask_iou) for r in model if r.status == "missed")
    # an unoccluded fruit: the model's amodal mask is nearly the truth and the robust centre within 5 mm
    zero = [r for r in matched if r.level == "zero" and r.strategy == "robust"]
    assert zero and all(r.mask_iou > 0.9 and r.err_centre_mm < 5.0 for r in zero)


def test_the_eval_command_flags_are_generated_from_its_typed_config() -> None:
    import argparse

    from harvest_bringup.localiser_eval_cli import register_eval
    from harvest_core.config import load_config, overrides_from_flags
    from harvest_core.errors import ConfigError

    parser = argparse.ArgumentParser()
    register_eval(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["eval-localiser", "--scenes", "3", "--match-iou", "0.7", "--min-amodal-px", "50"])
    cfg = load_config(EvalConfig, "eval_localiser", None, overrides_from_flags(args), environ={})
    assert (cfg.scenes, cfg.first_seed, cfg.match_iou, cfg.min_amodal_px) == (3, 1000, 0.7, 50)
    assert load_config(EvalConfig, "eval_localiser", None, ["input_size=depth"], environ={}).input_size == "depth"
    with pytest.raises(ConfigError, match="config field 'input_size'"):
        load_config(EvalConfig, "eval_localiser", None, ["input_size=100"], environ={})
    bad = parser.parse_args(["eval-localiser", "--scenes", "0", "--model", "none"])
    with pytest.raises(ConfigError, match="config field 'scenes': 0 must be >= 1"):
        bad.func(bad)
