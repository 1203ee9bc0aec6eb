"""Offline re-inference: run the perception Segmenter over a recording's frames and compare with its masks.

The output is a copy of the recording in which ``harvest/<robot>/perception/masks`` holds the new masks (stamped
and sequenced from their source frame, logged at frame receive time + inference time, so replaying it looks
like a live run of the new model), the recorded masks move to ``.../perception/masks/recorded`` (with their
Foxglove outlines), and the new masks get fresh Foxglove outlines. Needs ``harvest-record[reinfer]``.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from harvest.v1 import camera_pb2, perception_pb2
from harvest_core.config import load_config
from harvest_core.digest import file_sha256
from harvest_core.errors import ConfigError, DecodeError
from harvest_core.frames import decode_rgb
from harvest_core.keys import STREAMS
from harvest_core.masks import decode_mask

from . import __version__, reader
from .agreement import Agreement
from .config import ReinferOptions  # noqa: F401 (defined beside the other configs: harvest --help stays light)
from .constants import CHANNEL_DERIVED_FROM, CHANNEL_STREAM, METADATA_REINFER
from .errors import ReinferError
from .foxglove import DeriverOptions, FoxgloveDeriver
from .schemas import stream_for_topic
from .writer import RawSchema, RecordingWriter

log = logging.getLogger(__name__)

RECORDED_SUFFIX = "recorded"  # the recorded masks are kept under <masks key>/recorded


@dataclass
class ReinferResult:
    output: str
    model_id: str
    frames: int = 0
    instances_new: int = 0
    mean_inference_ms: float = 0.0
    agreement: Agreement = field(default_factory=Agreement)

    def to_dict(self) -> dict:
        return {
            "output": self.output,
            "model_id": self.model_id,
            "frames": self.frames,
            "instances_new": self.instances_new,
            "mean_inference_ms": round(self.mean_inference_ms, 3),
            "agreement": self.agreement.to_dict(),
        }


def _segmenter(opts: ReinferOptions):
    try:
        from harvest_perception.errors import PerceptionError
        from harvest_perception.segment import Segmenter, SegmentOptions, to_message
    except ImportError as exc:
        raise ReinferError(f"reinfer needs harvest-perception (pip install 'harvest-record[reinfer]'): {exc}") from exc
    try:  # the typed loader every service uses: unknown or malformed fields are named
        options = load_config(SegmentOptions, "reinfer", None, list(opts.overrides), environ={})
    except ConfigError as exc:
        raise ReinferError(f"--set: {exc}") from None
    try:
        seg = Segmenter(opts.model, options)
    except PerceptionError as exc:
        raise ReinferError(f"--model {opts.model}: {exc}") from exc
    return seg, to_message


def _robot_of(topic: str) -> str:
    return topic.split("/")[1]


def _masks_of(msg: perception_pb2.InstanceMasks) -> list:
    h, w = msg.image_height, msg.image_width
    out = []
    for inst in msg.instances:
        try:
            out.append(decode_mask(inst.amodal_mask, h, w))
        except DecodeError as exc:
            log.warning("frame seq %d: instance %d has an undecodable mask: %s", msg.header.seq, inst.instance_id, exc)
    return out


def reinfer(src: str, opts: ReinferOptions, progress: Callable[[int], None] | None = None) -> ReinferResult:
    """Re-run perception over ``src``; write ``opts.output``; return the agreement with the recorded masks."""
    # the whole file, before the model is loaded or any output written: a damaged chunk is one clear error
    info = reader.validate(src, opts.allow_truncated)
    seg, to_message = _segmenter(opts)
    model_id = seg.info.model_id
    result = ReinferResult(opts.output, model_id, agreement=Agreement(opts.iou_threshold))
    deriver = FoxgloveDeriver(DeriverOptions(robot=False)) if opts.foxglove else None  # masks only
    new_by_frame: dict[tuple[str, str, int], bytes] = {}
    recorded_by_frame: dict[tuple[str, str, int], bytes] = {}
    output_seq: dict[str, int] = {}
    busy_until: dict[str, int] = {}  # per mask key: log time the (simulated sequential) segmenter is free
    total_ms = 0.0
    meta = {
        METADATA_REINFER: {
            "source": str(Path(src).resolve()),
            "model": str(Path(opts.model).resolve()),
            "model_sha256": file_sha256(opts.model),
            "model_id": model_id,
            "segment_options": json.dumps(dataclasses.asdict(seg.options)),
            "harvest_record_version": __version__,
            "start_time_ns": str(time.time_ns()),
        }
    }
    for name, data in info.metadata.items():
        meta.setdefault(name, data)
    with RecordingWriter(opts.output, metadata=meta) as out:
        for m in reader.iter_messages(src, allow_truncated=opts.allow_truncated):
            st = stream_for_topic(m.topic)
            robot_masks = STREAMS["masks"].key(_robot_of(m.topic)) if m.topic.startswith("harvest/") else ""
            if robot_masks and (m.topic == robot_masks or m.topic.startswith(robot_masks + "/")):
                # The recorded masks (and what was derived from them) move aside; keep them for the comparison.
                new_topic = robot_masks + "/" + RECORDED_SUFFIX + m.topic[len(robot_masks) :]
                if m.topic == robot_masks:
                    rec = perception_pb2.InstanceMasks.FromString(m.data)
                    recorded_by_frame[(_robot_of(m.topic), rec.camera_id, rec.header.seq)] = m.data
                _copy(out, m, new_topic)
                continue
            _copy(out, m, m.topic)
            if st is None or st.name != "rgbd":
                continue
            frame = camera_pb2.RgbdFrame.FromString(m.data)
            if opts.camera and frame.camera_id != opts.camera:
                continue
            try:
                rgb = decode_rgb(frame)
            except DecodeError as exc:
                log.warning("%s seq %d: skipped, %s", m.topic, frame.header.seq, exc)
                continue
            run = seg.run(rgb)
            robot = _robot_of(m.topic)
            key = STREAMS["masks"].key(robot)
            seq = output_seq.get(key, 0)
            output_seq[key] = seq + 1
            msg = to_message(
                run.instances, run.image_hw, model_id, run.timings, stamp_ns=frame.header.stamp_ns,
                seq=frame.header.seq, frame_id=frame.header.frame_id, robot_id=frame.header.robot_id or robot,
                camera_id=frame.camera_id, output_seq=seq,
            )  # fmt: skip
            payload = msg.SerializeToString()
            # a live service segments one frame at a time: a frame waits while the previous one is processed
            log_time = max(m.log_time_ns, busy_until.get(key, 0)) + int(run.timings.total_ms * 1e6)
            busy_until[key] = log_time
            out.write(key, payload, log_time, frame.header.stamp_ns or None, perception_pb2.InstanceMasks,
                      {CHANNEL_STREAM: "masks"})  # fmt: skip
            if deriver is not None:
                for d in deriver.derive(key, "masks", msg):
                    out.write_derived(
                        d.topic, d.message, log_time, d.publish_time_ns or None, {CHANNEL_DERIVED_FROM: key}
                    )
            new_by_frame[(robot, frame.camera_id, frame.header.seq)] = payload
            result.frames += 1
            result.instances_new += len(run.instances)
            total_ms += run.timings.total_ms
            if progress is not None:
                progress(1)
        if result.frames == 0:
            raise ReinferError(f"{src}: no RGB-D frames{' of camera ' + opts.camera if opts.camera else ''} to segment")
        for k in sorted(new_by_frame.keys() & recorded_by_frame.keys()):
            rec = perception_pb2.InstanceMasks.FromString(recorded_by_frame[k])
            new = perception_pb2.InstanceMasks.FromString(new_by_frame[k])
            result.agreement.add_frame(_masks_of(rec), _masks_of(new))
        result.mean_inference_ms = total_ms / result.frames
        out.add_metadata(METADATA_REINFER + ".agreement", {k: str(v) for k, v in result.agreement.to_dict().items()})
    if not recorded_by_frame:
        log.warning("%s has no recorded masks to compare with", src)
    return result


def _copy(out: RecordingWriter, m: reader.RawMessage, topic: str) -> None:
    schema = RawSchema(m.schema_name, m.schema_encoding, m.schema_data, m.message_encoding) if m.schema_name else None
    out.write(topic, m.data, m.log_time_ns, m.publish_time_ns, None, m.channel_metadata, m.sequence, schema)
