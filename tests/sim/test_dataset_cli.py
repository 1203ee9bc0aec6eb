"""`harvest dataset` takes every DatasetConfig field as a flag (generated from the typed config, nested ones
too), with the short names the docs use; a bad value names its field and exits 2."""

from __future__ import annotations

import json

import pytest

from harvest_core.cli import build_parser, main


def _cfg(argv: list[str], environ: dict[str, str] | None = None):
    from harvest_core.cli import parse_args
    from harvest_core.config import load_config, overrides_from_flags
    from harvest_sim.cli import DEFAULT_OUT
    from harvest_sim.dataset import DatasetConfig

    args = parse_args(build_parser(), ["dataset", *argv])
    return load_config(
        DatasetConfig,
        "dataset",
        args.config,
        [*args.set, *overrides_from_flags(args)],
        environ=environ or {},
        base={"out_dir": DEFAULT_OUT},
    )


def test_short_and_nested_flags_reach_the_dataset_config(tmp_path) -> None:
    toml = tmp_path / "d.toml"
    toml.write_text("[dataset]\nseed = 4\n[dataset.labels]\nmin_amodal_px = 60\n")
    cfg = _cfg(
        ["--config", str(toml), "--train", "7", "--format", "png", "--domain", "all,-flare"]
        + ["--randomisation.fruits-per-tree", "3,5", "--set", "augmentation.rotation_deg=5"],
        environ={"HARVEST_DATASET__N_VAL": "3"},
    )
    assert (cfg.seed, cfg.n_train, cfg.n_val, cfg.image_format, cfg.labels.min_amodal_px) == (4, 7, 3, "png", 60)
    assert str(cfg.out_dir) == "data/citrus-amodal-v2" and cfg.randomisation.fruits_per_tree == (3, 5)
    assert "flare" not in cfg.randomisation.domain.factors and "sun" in cfg.randomisation.domain.factors
    assert cfg.augmentation.rotation_deg == 5.0


@pytest.mark.parametrize(
    ("argv", "field"),
    [(["--train", "-1"], "n_train"), (["--domain", "sun,nope"], "factors"), (["--width", "wide"], "width")],
)
def test_a_bad_dataset_flag_exits_2_naming_the_field(argv, field, tmp_path, caplog) -> None:
    assert main(["dataset", "--out", str(tmp_path / "d"), "--no-progress", *argv]) == 2
    assert field in caplog.text and not (tmp_path / "d").exists()


@pytest.mark.slow  # renders a dataset (about 12 s)
def test_a_tiny_dataset_from_flags(tmp_path, capsys) -> None:
    out = tmp_path / "d"
    argv = ["dataset", "--out", str(out), "--train", "2", "--val", "1", "--test", "1", "--views-per-tree", "2"]
    assert main([*argv, "--subset-crops", "1", "--no-progress", "--format", "png"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["counts"]["train"]["images"] == 2 and (out / "READY").is_file()
    assert sorted(p.suffix for p in (out / "images" / "train").iterdir()) == [".png", ".png"]
