"""`harvest reinfer`: the perception Segmenter over recorded frames, new masks written, agreement measured."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from harvest.v1 import perception_pb2
from harvest_core.frames import encode_rgbd, intrinsics_msg
from harvest_core.keys import STREAMS
from harvest_record import reader
from harvest_record.errors import ReinferError
from harvest_record.reinfer import ReinferOptions, reinfer
from harvest_record.writer import RecordingWriter
from tests.helpers import WAIT_S

from .conftest import HARVEST

pytestmark = pytest.mark.slow  # runs a model over a recording (about 13 s)

segment = pytest.importorskip("harvest_perception.segment", reason="harvest-perception is not installed")
seg_models = pytest.importorskip("tests.perception.seg_models")

RGBD = STREAMS["rgbd"].key("panda0", "wrist")
MASKS = STREAMS["masks"].key("panda0")
N_FRAMES = 4


@pytest.fixture(scope="module")
def models() -> tuple[Path, Path]:
    try:
        return seg_models.export_variant(seg_models.Variant()), seg_models.export_variant(
            seg_models.Variant(nc=3, nm=64, imgsz=(256, 416), seed=1)
        )
    except ImportError as exc:
        pytest.skip(f"exporting a test model needs the perception [train] extra: {exc}")


def _recording(path: Path, model: Path) -> list[perception_pb2.InstanceMasks]:
    """Frames and the masks `model` gives for them, as the live pipeline would have recorded them."""
    seg = segment.Segmenter(model)
    recorded = []
    with RecordingWriter(path) as w:
        for i in range(N_FRAMES):
            rgb = seg_models.synthetic_scene(240, 320, seed=i)
            depth = np.full((240, 320), 800, np.uint16)
            t = 1_000_000_000 + i * 1_000_000  # 1 ms apart: faster than the segmenter, frames queue as live
            frame = encode_rgbd(rgb, depth, intrinsics_msg(320, 240, 300, 300, 160, 120), t, i, "panda0")
            w.write(RGBD, frame.SerializeToString(), t, t, type(frame))
            run = seg.run(rgb)
            masks = segment.to_message(run.instances, run.image_hw, seg.info.model_id, run.timings, stamp_ns=t, seq=i,
                                       robot_id="panda0", camera_id="wrist", output_seq=i)  # fmt: skip
            w.write(MASKS, masks.SerializeToString(), t + 20_000_000, t, type(masks))
            recorded.append(masks)
    return recorded


def test_same_model_agrees_perfectly_and_output_is_a_replayable_recording(models, tmp_path):
    src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    recorded = _recording(src, models[0])
    assert sum(len(m.instances) for m in recorded) > 0  # the test model does produce instances
    res = reinfer(str(src), ReinferOptions(model=str(models[0]), output=str(out)))
    a = res.agreement.to_dict()
    assert res.frames == N_FRAMES and a["frames_compared"] == N_FRAMES
    assert a["precision"] == a["recall"] == a["frame_iou_mean"] == 1.0
    assert a["instances_new"] == a["instances_recorded"] == sum(len(m.instances) for m in recorded)
    msgs = list(reader.iter_messages(out))
    topics = {m.topic for m in msgs}
    assert {RGBD, MASKS, MASKS + "/recorded", MASKS + "/foxglove/annotations"} <= topics
    new = [perception_pb2.InstanceMasks.FromString(m.data) for m in msgs if m.topic == MASKS]
    assert [m.header.seq for m in new] == list(range(N_FRAMES))
    assert [m.header.stamp_ns for m in new] == [m.header.stamp_ns for m in recorded]
    kept = [m.data for m in msgs if m.topic == MASKS + "/recorded"]
    assert kept == [m.SerializeToString() for m in recorded]
    info = reader.scan(out)
    assert info.metadata["harvest.reinfer"]["model_id"] == res.model_id
    assert info.metadata["harvest.reinfer.agreement"]["precision"] == "1.0"


def test_other_model_via_cli_reports_statistics(models, tmp_path):
    src, out = tmp_path / "in.mcap", tmp_path / "out.mcap"
    _recording(src, models[0])
    p = subprocess.run([HARVEST, "reinfer", str(src), "--model", str(models[1]), "-o", str(out), "--json",
                        "--set", "conf=0.2"], capture_output=True, text=True, timeout=WAIT_S * 4)  # fmt: skip
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout.strip().splitlines()[-1])
    a = d["agreement"]
    assert d["frames"] == N_FRAMES and a["frames_compared"] == N_FRAMES
    assert 0.0 <= a["frame_iou_mean"] <= 1.0 and 0.0 <= a["precision"] <= 1.0
    assert a["instances_new"] == d["instances_new"]
    assert sum(1 for m in reader.iter_messages(out) if m.topic == MASKS) == N_FRAMES


def test_bad_inputs_fail_clearly(models, tmp_path):
    src = tmp_path / "in.mcap"
    with RecordingWriter(src) as w:
        w.write(MASKS, perception_pb2.InstanceMasks().SerializeToString(), 1, 1, perception_pb2.InstanceMasks)
    with pytest.raises(ReinferError, match="no RGB-D frames"):
        reinfer(str(src), ReinferOptions(model=str(models[0]), output=str(tmp_path / "o.mcap")))
    with pytest.raises(ReinferError, match="--model"):
        ReinferOptions(model=str(tmp_path / "missing.onnx"), output=str(tmp_path / "o2.mcap"))
    with pytest.raises(ReinferError, match="--set: config field 'nope': unknown field"):
        reinfer(str(src), ReinferOptions(model=str(models[0]), output=str(tmp_path / "o3.mcap"), overrides=["nope=1"]))
    bad_model = tmp_path / "bad.onnx"
    bad_model.write_bytes(b"not onnx")
    with pytest.raises(ReinferError, match="bad.onnx"):
        reinfer(str(src), ReinferOptions(model=str(bad_model), output=str(tmp_path / "o4.mcap")))
