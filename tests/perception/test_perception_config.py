"""PerceptionConfig: defaults, TOML/env/flags, and errors that name the field."""

from __future__ import annotations

import pytest

from harvest_core.config import add_config_arguments, load_config, overrides_from_flags
from harvest_core.errors import ConfigError
from harvest_perception.config import MODELS_DIR, PerceptionConfig, resolve_model_path
from harvest_perception.service import SPEC, add_arguments, overrides_from_args


def test_defaults_are_ultralytics_predict_defaults():
    cfg = PerceptionConfig()
    assert (cfg.conf, cfg.iou, cfg.max_det, cfg.mask_threshold) == (0.25, 0.7, 300, 0.5)
    assert cfg.providers == ["cpu"] and cfg.model_path == MODELS_DIR / "gda-yolo11n.onnx"


@pytest.mark.parametrize(
    ("override", "field"),
    [
        ("conf=1.5", "conf"),
        ("iou=-0.1", "iou"),
        ("max_det=0", "max_det"),
        ("mask_threshold=1", "mask_threshold"),
        ("mask_codec=png", "mask_codec"),
        ("providers=gpu", "providers"),
        ("intra_op_threads=-1", "intra_op_threads"),
        ("camera_id=a/b", "camera_id"),
        ("expected_width=640", "expected_width"),
        ("classes=[-1]", "classes"),
        ("model=/no/such.onnx", "model"),
        ("confidence=0.3", "confidence"),
        ("input_size=300", "input_size"),
        ("input_size=-32", "input_size"),
        ("min_input_size=0", "min_input_size"),
        ("max_fruit_input_px=4", "max_fruit_input_px"),
        ("fruit_diameter_m=0.9", "fruit_diameter_m"),
    ],
)
def test_bad_values_name_the_field(override, field):
    with pytest.raises(ConfigError) as err:
        load_config(PerceptionConfig, "perception", None, [override], environ={})
    assert err.value.field == field


def test_toml_env_and_flags(tmp_path, model_320):
    toml = tmp_path / "p.toml"
    toml.write_text(f'[perception]\nmodel = "{model_320}"\nconf = 0.4\nproviders = ["cpu"]\nclasses = [0]\n')
    cfg = load_config(PerceptionConfig, "perception", toml, ["iou=0.5"], environ={"HARVEST_PERCEPTION__MAX_DET": "10"})
    assert (cfg.conf, cfg.iou, cfg.max_det, cfg.classes) == (0.4, 0.5, 10, [0])
    opts = cfg.segment_options()
    assert opts.classes == (0,) and opts.max_det == 10


def test_service_flags_become_overrides(model_320):
    import argparse

    p = argparse.ArgumentParser()
    add_arguments(p)
    add_config_arguments(p, PerceptionConfig, SPEC.flag_aliases)
    args = p.parse_args(
        ["--model", str(model_320), "--provider", "cuda", "--provider", "cpu", "--threads", "4", "--conf", "0.3"]
    )
    assert overrides_from_args(args) == [f"model={model_320}", "providers=cuda,cpu"]
    assert overrides_from_flags(args) == ["conf=0.3", "intra_op_threads=4"]  # generated from the typed fields
    assert SPEC.name == "perception" and SPEC.config_type is PerceptionConfig


def test_model_names_resolve_under_the_packaged_folder(tmp_path):
    assert resolve_model_path("") == MODELS_DIR / "gda-yolo11n.onnx"
    assert resolve_model_path(str(tmp_path / "x.onnx")) == tmp_path / "x.onnx"
