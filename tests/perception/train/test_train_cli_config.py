"""`harvest train | export | eval` take their flags from the typed configs (generated, like the services'):
defaults < --config TOML < HARVEST_<TOOL>__<FIELD> < --set < flags, and every bad value names its field."""

from __future__ import annotations

import pytest

from harvest_core.cli import build_parser
from harvest_core.errors import ConfigError


def _parse(argv: list[str]):
    return build_parser().parse_args(argv)


def test_train_flags_env_toml_and_set_reach_the_train_config(tmp_path, monkeypatch) -> None:
    from harvest_perception.train.cli import _load, _resolve_model
    from harvest_perception.train.config import TrainConfig

    toml = tmp_path / "train.toml"
    toml.write_text('[train]\nepochs = 12\nbatch = 16\nproject = "runs/x"\n')
    monkeypatch.setenv("HARVEST_TRAIN__BATCH", "4")  # env beats the file
    args = _parse(["train", "--config", str(toml), "--epochs", "40", "--cache", "--exist-ok", "--set", "seed=3"])
    cfg = _load(TrainConfig, "train", args)
    assert (cfg.epochs, cfg.batch, cfg.seed, cfg.cache, cfg.exist_ok) == (40, 4, 3, True, True)
    assert str(cfg.project) == "runs/x" and cfg.threads is None and cfg.plots is True
    assert _resolve_model("B") == "yolo11n-seg.yaml"


def test_train_model_sets_the_default_model_id(monkeypatch) -> None:
    import harvest_perception.train.cli as cli

    seen = {}
    monkeypatch.setattr("harvest_perception.train.trainer.run_training", lambda cfg: seen.setdefault("cfg", cfg))
    assert cli._train(_parse(["train", "--model", "B", "--epochs", "2", "--plots", "false"])) == 0
    cfg = seen["cfg"]
    assert (cfg.model, cfg.model_id, cfg.epochs, cfg.plots) == ("yolo11n-seg.yaml", "yolo11n", 2, False)
    seen.clear()
    cli._train(_parse(["train", "--model", "B", "--model-id", "mine"]))
    assert seen["cfg"].model_id == "mine"


def test_the_schedule_flags_reach_ultralytics() -> None:
    """A continued run (lab/scripts/continue-models-v2.sh) sets its own rate, decay and warm-up."""
    from harvest_perception.train.cli import _load
    from harvest_perception.train.config import TrainConfig
    from harvest_perception.train.trainer import _overrides

    cfg = _load(TrainConfig, "train", _parse(["train", "--lr0", "0.002", "--lrf", "0.05", "--warmup-epochs", "0"]))
    overrides = _overrides(cfg)
    assert (overrides["lr0"], overrides["lrf"], overrides["warmup_epochs"]) == (0.002, 0.05, 0.0)
    default = _overrides(_load(TrainConfig, "train", _parse(["train"])))
    assert (default["lrf"], default["warmup_epochs"]) == (0.01, 3.0)  # Ultralytics' own defaults


@pytest.mark.parametrize(
    ("argv", "field"),
    [
        (["train", "--epochs", "x"], "epochs"),
        (["train", "--imgsz", "100"], "imgsz"),
        (["train", "--set", "momentum=1.5"], "momentum"),
        (["train", "--lrf", "0"], "lrf"),
        (["train", "--warmup-epochs", "-1"], "warmup_epochs"),
        (["train", "--set", "nope=1"], "nope"),
        (["export", "w.pt", "--model-id", "m"], "output"),
        (["export", "w.pt", "--output", "m.txt", "--model-id", "m"], "output"),
        (["export", "w.pt", "--output", "m.onnx", "--model-id", "m", "--opset", "9"], "opset"),
    ],
)
def test_a_bad_tool_value_is_a_config_error_naming_the_field(argv: list[str], field: str) -> None:
    from harvest_perception.train.cli import _load
    from harvest_perception.train.config import ExportConfig, TrainConfig

    args = _parse(argv)
    with pytest.raises(ConfigError, match=f"config field '{field}'"):
        if argv[0] == "train":
            _load(TrainConfig, "train", args)
        else:
            _load(ExportConfig, "export", args, base={"weights": str(args.weights)})


def test_eval_models_and_subsets_come_from_their_own_flags(tmp_path) -> None:
    from harvest_perception.train.cli import _load, _subsets
    from harvest_perception.train.config import EvalConfig

    for name in ("low", "high"):
        (tmp_path / "occ" / name).mkdir(parents=True)
        (tmp_path / "occ" / name / "data.yaml").write_text("x")
    (tmp_path / "m.onnx").write_text("x")
    (tmp_path / "data.yaml").write_text("x")
    args = _parse(
        ["eval", "--model", f"a={tmp_path / 'm.onnx'}", "--data", str(tmp_path / "data.yaml"), "--conf", "0.2"]
    )
    base = {"models": dict(args.model), "subsets": _subsets(tmp_path / "occ", [])}
    cfg = _load(EvalConfig, "eval", args, base=base)
    assert list(cfg.subsets) == ["low", "high"] and cfg.conf == 0.2 and cfg.models["a"].name == "m.onnx"
    with pytest.raises(ConfigError, match="config field 'subsets_root'"):
        _subsets(tmp_path / "none", [])
