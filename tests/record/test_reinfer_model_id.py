"""`harvest reinfer` takes its model as `run perception` and `segment` do: none (the packaged default) or an id."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.keys import STREAMS
from harvest_record.errors import ReinferError
from harvest_record.reinfer import ReinferOptions

pconfig = pytest.importorskip("harvest_perception.config", reason="harvest-perception is not installed")

RGBD = STREAMS["rgbd"].key("panda0", "wrist")


def test_the_model_defaults_to_the_packaged_one_and_takes_an_id(tmp_path):
    packaged = pconfig.MODELS_DIR / pconfig.DEFAULT_MODEL
    assert ReinferOptions(output=str(tmp_path / "a.mcap")).model == str(packaged)
    assert ReinferOptions(output=str(tmp_path / "a.mcap"), model="yolo11n").model == str(
        pconfig.MODELS_DIR / "yolo11n.onnx"
    )
    with pytest.raises(ReinferError, match="no such ONNX file or packaged model id: nope"):
        ReinferOptions(output=str(tmp_path / "a.mcap"), model="nope")


def test_cli_without_model_runs_the_packaged_model(tmp_path):
    from harvest_core.cli import main
    from harvest_record.writer import RecordingWriter

    src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    with RecordingWriter(src) as w:
        rgb = np.full((96, 128, 3), 60, np.uint8)
        frame = encode_rgbd(rgb, np.full((96, 128), 800, np.uint16), intrinsics_msg(128, 96, 100, 100, 64, 48),
                            1_000_000_000, 0, "panda0")  # fmt: skip
        w.write(RGBD, frame.SerializeToString(), 1_000_000_000, 1_000_000_000, type(frame))
    assert main(["reinfer", str(src), "-o", str(out)]) == 0
    assert out.is_file()
    from harvest_record import reader

    meta = reader.scan(str(out)).metadata
    assert any(json.dumps(v).find("gda-yolo11n") >= 0 for v in meta.values())
