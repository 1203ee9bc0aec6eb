"""Frame intake: decode an ``RgbdFrame``'s RGB, reject what cannot be segmented, account for lost frames.

Pure (no Zenoh): the service feeds it frames and counts what it says; the tests feed it frames directly.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from harvest.v1 import camera_pb2
from harvest_core.errors import DecodeError
from harvest_core.frames import AnyRgbdFrame, decode_rgb

__all__ = ["FrameIntake", "Rejected", "SeqTracker"]


@dataclass(frozen=True)
class Rejected:
    """Why a frame was not segmented: ``reason`` is the drop-reason counter name, ``detail`` goes to the log."""

    reason: str  # wrong_size | undecodable | over_budget
    detail: str


class FrameIntake:
    """Decodes frames to HxWx3 uint8 RGB, refusing wrong sizes and payloads that do not decode.

    Every size check comes before the decoder: a frame whose size disagrees with its intrinsics, with the
    expected size or with ``max_pixels`` is never decoded. With ``budget_s``, a frame whose decoding ran longer
    than that (on ``clock``) is refused as ``over_budget``: its inference is not worth starting."""

    def __init__(
        self,
        expected_hw: tuple[int, int] | None = None,
        max_pixels: int = 4096 * 4096,
        budget_s: float | None = None,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.expected_hw = expected_hw
        self.max_pixels = max_pixels
        self.budget_s = budget_s
        self.clock = clock

    def over_budget(self, frame: AnyRgbdFrame, t0: float) -> Rejected | None:
        """``over_budget`` when the work on this frame since ``t0`` (on ``clock``) ran past the budget."""
        elapsed = self.clock() - t0
        if self.budget_s is not None and elapsed > self.budget_s:
            return Rejected("over_budget", f"frame seq {frame.header.seq}: {elapsed:.2f} s > budget {self.budget_s} s")
        return None

    def rgb(self, frame: AnyRgbdFrame) -> np.ndarray | Rejected:
        t0 = self.clock()
        h, w = frame.height, frame.width
        if h == 0 or w == 0:
            return Rejected("wrong_size", f"frame seq {frame.header.seq} declares {w}x{h}")
        if self.expected_hw is not None and (h, w) != self.expected_hw:
            eh, ew = self.expected_hw
            return Rejected("wrong_size", f"frame seq {frame.header.seq} is {w}x{h}, expected {ew}x{eh}")
        if h * w > self.max_pixels:
            return Rejected("wrong_size", f"frame seq {frame.header.seq} is {w}x{h}, over {self.max_pixels} pixels")
        intr = frame.intrinsics
        # intrinsics that give a size must give this one, both sides of it (a half-set size disagrees too)
        if (intr.width or intr.height) and (intr.width, intr.height) != (w, h):
            return Rejected(
                "wrong_size",
                f"frame seq {frame.header.seq} is {w}x{h} but its intrinsics are {intr.width}x{intr.height}",
            )
        try:
            rgb = decode_rgb(frame)
        except DecodeError as exc:
            reason = "wrong_size" if frame.rgb_encoding == camera_pb2.RGB_ENCODING_RGB8 else "undecodable"
            return Rejected(reason, f"frame seq {frame.header.seq}: {exc}")
        return self.over_budget(frame, t0) or rgb


class SeqTracker:
    """Counts frames that never reached us, from gaps in the source's sequence numbers.

    ``gap_frames`` is every skipped seq; those we superseded ourselves are counted separately by the channel, so
    ``gap_frames - superseded`` is what the network (or the publisher) lost. A seq going backwards (a restarted
    source, a simulator reset) restarts the tracking.
    """

    def __init__(self) -> None:
        self.last_seq: int | None = None
        self.gap_frames = 0
        self.restarts = 0

    def update(self, seq: int) -> None:
        if self.last_seq is not None:
            if seq > self.last_seq:
                self.gap_frames += seq - self.last_seq - 1
            else:
                self.restarts += 1
        self.last_seq = seq
