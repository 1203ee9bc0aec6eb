"""record / replay / foxglove take a flag for every field of their typed configs (generated, as `harvest run`)."""

from __future__ import annotations

import dataclasses

import pytest

from harvest_core.cli import build_parser
from harvest_core.config import config_fields, load_config, overrides_from_flags


def _parse(*argv: str):
    return build_parser().parse_args(list(argv))


@pytest.mark.parametrize(
    ("command", "config_type"),
    [("record", "RecordConfig"), ("replay", "ReplayConfig"), ("foxglove", "BridgeConfig")],
)
def test_every_config_field_has_a_flag(command, config_type):
    from harvest_record import config

    cls = getattr(config, config_type)
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, type(parser._subparsers._group_actions[0])))
    options = set(sub.choices[command]._option_string_actions)
    missing = []
    for path, _tp, _default in config_fields(cls):
        flag = "--" + path.replace("_", "-")
        if path in ("robot_id", "log_level", "keys", "input", "output") or path.startswith("zenoh"):
            continue  # --robot, --log-level, the positionals, the zenoh flags
        if flag not in options and path not in ("start_s", "wait_for_subscribers_s", "deploy_config"):
            missing.append(flag)
    assert not missing, f"harvest {command} lacks {missing}"


def test_generated_replay_flags_reach_the_config(tmp_path):
    from harvest_record.config import ReplayConfig

    mcap = tmp_path / "r.mcap"
    mcap.write_bytes(b"")  # the config checks only that the file exists
    args = _parse("replay", str(mcap), "--keep-stamps", "--force-live", "false", "--fast", "-r", "2")
    ov = overrides_from_flags(args)
    assert "keep_stamps=true" in ov and "force_live=false" in ov and "fast=true" in ov
    cfg = load_config(ReplayConfig, "replay", None, [f"input={mcap}", f"rate={args.rate}", *ov])
    assert cfg.keep_stamps and not cfg.force_live and cfg.fast and cfg.rate == 2.0


def test_generated_record_flags_reach_nested_fields(tmp_path):
    from harvest_record.config import RecordConfig

    args = _parse(
        "record", "-o", str(tmp_path / "x.mcap"), "--foxglove-view.jpeg-quality", "55", "--compression", "lz4"
    )
    cfg = load_config(RecordConfig, "record", None, [f"output={args.output}", *overrides_from_flags(args)])
    assert cfg.foxglove_view.jpeg_quality == 55 and cfg.compression == "lz4"
    with pytest.raises(Exception, match="jpeg_quality"):
        load_config(RecordConfig, "record", None, [f"output={args.output}", "foxglove_view.jpeg_quality=0"])
    assert dataclasses.fields(RecordConfig)  # a dataclass, so the generated flags stay in step with it


def test_reinfer_flags_are_generated_from_its_options(tmp_path):
    from harvest_record.cli import reinfer_options

    model = tmp_path / "m.onnx"
    model.write_bytes(b"x")  # the options check only that it exists
    args = _parse("reinfer", "in.mcap", "--model", str(model), "-o", str(tmp_path / "o.mcap"), "--iou-threshold",
                  "0.7", "--allow-truncated", "--camera", "left", "--no-foxglove", "--set", "conf=0.3")  # fmt: skip
    opts = reinfer_options(args)
    assert (opts.iou_threshold, opts.allow_truncated, opts.camera, opts.foxglove) == (0.7, True, "left", False)
    assert opts.overrides == ["conf=0.3"]
