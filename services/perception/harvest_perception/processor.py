"""One frame's way through perception, whichever path runs it: intake (size checks, RGB decoding), the input
size from the depth, segmentation, the masks message and its accounting.

Pure (no Zenoh): :class:`FrameProcessor` counts on a :class:`~harvest_core.stats.StreamCounters`, writes health
info into a dict and hands each message to ``publish``; the service passes its node's, the tests their own. The
sequential path calls :meth:`FrameProcessor.process` per frame; the pipelined one
(:class:`~harvest_perception.pipeline.FramePipeline`) calls :meth:`decode`, :meth:`emit` and :meth:`drop` from
its stages, so both decode, size and publish a frame alike.
"""

from __future__ import annotations

import logging
import time
from collections import deque
from collections.abc import Callable, MutableMapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from harvest.v1 import perception_pb2
from harvest_core.errors import DecodeError
from harvest_core.frames import decode_depth
from harvest_core.stats import StreamCounters

from .input_size import InputSizer
from .intake import FrameIntake, Rejected, SeqTracker
from .segment import Segmenter, SegmentResult, to_message

__all__ = ["Decoded", "FrameProcessor"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Decoded:
    """A frame ready for segmentation: its RGB and the input size it runs at (None: the segmenter's own)."""

    rgb: np.ndarray
    input_size: int | None = None


class FrameProcessor:
    """``warn(msg, *args)``: where bad frames are reported (rate-limited by the caller); ``clock``: the
    per-frame budget's and the latency's clock."""

    def __init__(
        self,
        segmenter: Segmenter,
        intake: FrameIntake,
        counters: StreamCounters,
        publish: Callable[[Any], None],
        *,
        robot_id: str,
        camera_id: str,
        codec: perception_pb2.MaskCodec,
        sizer: InputSizer | None = None,
        info: MutableMapping[str, str] | None = None,
        warn: Callable[..., None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.segmenter, self.intake, self.counters, self.sizer = segmenter, intake, counters, sizer
        self._publish = publish
        self.robot_id, self.camera_id, self.codec = robot_id, camera_id, codec
        self.info: MutableMapping[str, str] = info if info is not None else {}
        self._warn = warn or log.warning
        self.clock = clock
        self.seqs = SeqTracker()
        self.output_seq = 0
        self._recent_ms: deque[float] = deque(maxlen=100)  # per frame: in-process latency, arrival to masks
        self._inference_ms: deque[float] = deque(maxlen=100)

    def decode(self, frame: Any, t0: float | None = None) -> Decoded | Rejected:
        """The frame's RGB and input size, or why it is not segmented. ``t0``: when its work began (the budget
        covers decoding and sizing together)."""
        t0 = self.clock() if t0 is None else t0
        self.seqs.update(frame.header.seq)
        rgb = self.intake.rgb(frame)
        if isinstance(rgb, Rejected) or self.sizer is None:
            return rgb if isinstance(rgb, Rejected) else Decoded(rgb)
        input_size = None
        try:
            input_size = self.sizer(decode_depth(frame), frame.intrinsics.fx)
            if self.sizer.chosen[input_size] == 1:
                log.info("first frame at input %dx%d (frame seq %d)", input_size, input_size, frame.header.seq)
        except DecodeError as exc:  # no usable depth: this frame runs at the default size
            self._warn("frame seq %d: depth unusable for the input size (%s)", frame.header.seq, exc)
        self.info["input_sizes"] = self.sizer.summary()
        late = self.intake.over_budget(frame, t0)
        return late if late is not None else Decoded(rgb, input_size)

    def drop(self, reason: str, detail: str) -> None:
        self.counters.on_dropped(reason)
        if reason != "superseded":
            self._warn("dropped %s: %s", reason, detail)

    def emit(self, frame: Any, result: SegmentResult, latency_ms: float) -> None:
        """Publish the frame's masks and account for them."""
        msg = to_message(
            result.instances,
            result.image_hw,
            self.segmenter.info.model_id,
            result.timings,
            self.codec,
            stamp_ns=frame.header.stamp_ns,
            seq=frame.header.seq,
            frame_id=frame.header.frame_id,
            robot_id=self.robot_id,
            camera_id=frame.camera_id or self.camera_id,
            output_seq=self.output_seq,
        )
        self._publish(msg)
        self.output_seq += 1
        self.counters.on_processed()
        self._recent_ms.append(latency_ms)
        self._inference_ms.append(result.timings.inference_ms)
        self.info["latency_ms_mean_last100"] = f"{sum(self._recent_ms) / len(self._recent_ms):.1f}"
        self.info["inference_ms_mean_last100"] = f"{sum(self._inference_ms) / len(self._inference_ms):.1f}"
        superseded = self.counters.drop_reasons.get("superseded", 0)
        self.info["frames_lost_upstream"] = str(max(self.seqs.gap_frames - superseded, 0))
        self.info["source_restarts"] = str(self.seqs.restarts)

    def process(self, frame: Any) -> None:
        """One frame at a time (the sequential path): decoded, sized, segmented and published, or counted."""
        t0 = self.clock()
        try:
            got = self.decode(frame, t0)
        except Exception:  # a decoder bug on one frame must not stop the stream
            self.counters.on_dropped("handler_error")
            log.exception("decoding frame seq %d failed", frame.header.seq)
            return
        if isinstance(got, Rejected):
            self.drop(got.reason, got.detail)
            return
        try:
            result = self.segmenter.run(got.rgb, got.input_size)
        except Exception:  # a model/runtime failure on one frame must not stop the stream
            self.counters.on_dropped("inference_error")
            log.exception("segmentation of frame seq %d failed", frame.header.seq)
            return
        self.emit(frame, result, (self.clock() - t0) * 1e3)
