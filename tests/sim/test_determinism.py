"""Same seed, same bytes: scene frames and the dataset generator."""

from __future__ import annotations

import json

import numpy as np
import pytest


def _frames(seed: int):
    from harvest_sim.scene import HarvestScene

    with HarvestScene.from_seed(seed, occlusion_levels=["low", "high"]) as s:
        s.set_gripper(0.05)
        s.step(50)
        rgb1, depth1, _ = s.render_rgbd()
        s.step(50)
        rgb2, depth2, _ = s.render_rgbd()
        return rgb1.tobytes() + depth1.tobytes() + rgb2.tobytes() + depth2.tobytes(), s.joint_positions()


@pytest.mark.slow  # renders twice (about 4 s)
def test_same_seed_gives_byte_identical_frames():
    a, qa = _frames(21)
    b, qb = _frames(21)
    c, _ = _frames(22)
    assert a == b
    assert np.array_equal(qa, qb)
    assert a != c


@pytest.mark.slow
def test_dataset_generator_is_deterministic_and_resumable(tmp_path):
    from harvest_sim.dataset import DatasetConfig, DatasetGenerator, DatasetVersionError

    def make(out, seed=4):
        cfg = DatasetConfig(
            out_dir=out, seed=seed, n_train=3, n_val=1, n_test=1, views_per_tree=2, subset_crops_per_class=1
        )
        return DatasetGenerator(cfg, progress=False).run()

    first = make(tmp_path / "a")
    # Resume: drop one image's sidecar and its files, rerun, expect the very same bytes.
    for p in (tmp_path / "a").rglob("train_0001_00*"):
        p.unlink()
    again = make(tmp_path / "a")
    other = make(tmp_path / "b")
    assert first["sha256"] == again["sha256"] == other["sha256"]
    with pytest.raises(DatasetVersionError):  # another config must not resume into this folder
        make(tmp_path / "a", seed=5)
    ready = json.loads((tmp_path / "a" / "READY").read_text())
    assert ready["counts"]["train"]["images"] == 3
