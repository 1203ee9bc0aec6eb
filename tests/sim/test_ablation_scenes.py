"""The scene variants of lab/scripts/domain-ablation.py are valid `harvest dataset` flags; each changes the views, or
only the label policy."""

from __future__ import annotations

from dataclasses import replace

import pytest

from harvest_core.config import load_config, overrides_from_flags
from harvest_sim.cli import dataset_parser
from harvest_sim.dataset import DatasetConfig
from harvest_sim.domain import parse_factors
from tests.helpers import REPO, load_script


def _ablation():
    return load_script("domain-ablation.py")


def _config(flags: list[str]) -> DatasetConfig:
    args = dataset_parser().parse_args(["--out", "unused", *flags])
    return load_config(DatasetConfig, "dataset", None, [*args.set, *overrides_from_flags(args)], environ={})


@pytest.mark.parametrize("scene", sorted(_ablation().SCENES))
def test_each_scene_parses_and_changes_only_the_view_ranges_or_the_labels(scene):
    ab = _ablation()
    base = _config(["--randomisation.domain.factors", ab._spec("all")])
    cfg = _config(["--randomisation.domain.factors", ab._spec("+" + scene), *ab.SCENES[scene]])
    if scene in ab.APPEARANCE_SCENES:  # the same views and labels, other colours (and the factors it names)
        assert cfg.randomisation.domain != base.randomisation.domain and cfg.labels == base.labels
        assert replace(cfg.randomisation, domain=base.randomisation.domain) == base.randomisation
        assert cfg.randomisation.domain.factors == parse_factors(ab._spec("+" + scene))  # as the table says
        return
    assert cfg.randomisation.domain == base.randomisation.domain  # every factor of `all`, as the table compares
    if scene in ab.LABEL_SCENES:  # the same views, another label policy
        assert cfg.randomisation == base.randomisation and cfg.labels != base.labels
    else:  # its own ranges, the same labels
        assert cfg.randomisation != base.randomisation and cfg.labels == base.labels
    assert (cfg.augmentation, cfg.seed, cfg.n_train) == (
        base.augmentation,
        base.seed,
        base.n_train,
    )


def test_far_scene_is_the_far_view_set_of_the_far_training_run():
    """lab/scripts/train-far-views.sh renders the same views as the `+far` scene it was measured by."""
    ab = _ablation()
    script = ((REPO / "lab/scripts") / "train-far-views.sh").read_text()
    assert " ".join(ab.SCENES["far"]) in script


def test_combined_yaml_of_the_later_phases(tmp_path):
    """lab/scripts/lib/combined-data.sh writes the data.yaml the fine-tunes after `v2-480` train on: every training folder, one val
    and one test folder, all under data/."""
    import subprocess

    import yaml

    lib = (REPO / "lab/scripts") / "lib/combined-data.sh"
    out = tmp_path / "c.yaml"
    cmd = f'source "{lib}"; combined_yaml "{out}" a/images/val a/images/test a/images/train b/images/train'
    subprocess.run(["bash", "-c", cmd], check=True, cwd=tmp_path)
    doc = yaml.safe_load(out.read_text())
    assert doc == {
        "path": f"{tmp_path}/data",
        "train": ["a/images/train", "b/images/train"],
        "val": "a/images/val",
        "test": "a/images/test",
        "names": {0: "citrus"},
    }
    for script in ("train-close-range.sh", "train-far-views.sh", "train-sunlit.sh"):
        assert "combined_yaml" in ((REPO / "lab/scripts") / script).read_text(), script


def test_variants_start_from_the_fixed_epoch40_weights_not_the_packaged_model():
    # the packaged model is replaced when a better one is installed; the table's variants all start from one file
    # (the checkpoint is not committed; lab/scripts/train-models-v2.sh writes it there)
    ab = _ablation()
    assert ab.START_PT.relative_to(ab.REPO).as_posix() == "lab/training/v2/gda-yolo11n/portable.pt"
