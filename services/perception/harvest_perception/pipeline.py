"""A pipelined segmenter: decode + letterbox, inference and post-process + encode overlap on different frames.

Pure (threads and numpy; no Zenoh): the service feeds it frames with :meth:`FramePipeline.submit` and gets each
result through ``emit``; the tests feed it arrays. Three stages, each in its own thread:

    submit -> [prepare: decode, letterbox] -> slot (newest wins) -> [infer] -> queue (bounded) -> [finish] -> emit

- The slot between preparing and inference holds one frame: a newer prepared frame replaces a waiting one, which
  is counted ``superseded`` (the robot wants the newest view, not a backlog). The intake in front of ``prepare``
  is newest-wins too (``submit`` replaces a frame not yet taken).
- The queue between inference and finishing is bounded and blocking (``finish_queue``): post-processing is far
  cheaper than inference, so it never holds inference up for long, and nothing queues without bound.
- Letterbox input tensors come from a pool of three per input size (one being filled, one waiting, one in
  inference; a frame whose ``decode`` gives a :class:`~harvest_perception.processor.Decoded` with an input size
  is letterboxed to that size), the model
  outputs are copied out of the runtime's reused buffers, and ``finish`` runs in one thread (it reuses the mask
  decoder's buffers), so no two frames ever share a buffer.

onnxruntime and OpenVINO release the GIL while they compute, so the Python stages run while the model does: the
service's rate approaches the inference rate instead of the sum of the stages.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .intake import Rejected
from .preprocess import Letterbox
from .processor import Decoded
from .segment import Inferred, Prepared, Segmenter, SegmentResult

__all__ = ["FramePipeline", "PipelineStats"]

log = logging.getLogger(__name__)

LETTERBOX_POOL = 3  # filling, waiting in the slot, in inference


@dataclass
class _Job:
    frame: Any
    submitted_s: float
    prepared: Prepared | None = None
    inferred: Inferred | None = None


@dataclass
class PipelineStats:
    """Counts and the last frame's latency through the stages (perf_counter seconds, one process)."""

    submitted: int = 0
    emitted: int = 0
    superseded: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    last_latency_ms: float = 0.0  # submit -> emit of the last emitted frame

    def drop(self, reason: str) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + 1


class _NewestSlot:
    """One item; a put replaces what is waiting (returned, so its owner can release it)."""

    def __init__(self) -> None:
        self._item: _Job | None = None
        self._cond = threading.Condition()
        self._closed = False

    def put(self, item: _Job) -> _Job | None:
        with self._cond:
            old, self._item = self._item, item
            self._cond.notify()
            return old

    def get(self, timeout: float) -> _Job | None:
        with self._cond:
            if self._item is None and not self._closed:
                self._cond.wait(timeout)
            item, self._item = self._item, None
            return item

    def close(self) -> None:
        with self._cond:
            self._closed = True
            self._cond.notify_all()


class FramePipeline:
    """Runs :class:`Segmenter`'s stages on three threads. ``decode(frame)`` gives the frame's RGB (or a
    :class:`Decoded`: the RGB and the input size it runs at) or a :class:`Rejected`; ``emit(frame, result, latency_ms)`` is called from the finishing thread, in frame order;
    ``on_drop(reason)`` for each frame that does not come out (superseded, rejected, a stage's error)."""

    def __init__(
        self,
        segmenter: Segmenter,
        decode: Callable[[Any], np.ndarray | Decoded | Rejected],
        emit: Callable[[Any, SegmentResult, float], None],
        on_drop: Callable[[str, str], None] | None = None,
        finish_queue: int = 2,
    ) -> None:
        self.segmenter = segmenter
        self._decode, self._emit = decode, emit
        self._on_drop = on_drop or (lambda reason, detail: None)
        self.stats = PipelineStats()
        self._lock = threading.Lock()
        self._intake = _NewestSlot()
        self._slot = _NewestSlot()
        self._done: queue.Queue[_Job | None] = queue.Queue(maxsize=max(finish_queue, 1))
        self._pools: dict[tuple[int, int], queue.Queue[Letterbox]] = {}
        self._pool_for(None)
        self._stop = threading.Event()
        self._threads = [
            threading.Thread(target=self._guard, args=(self._prepare_loop,), name="perception-prepare", daemon=True),
            threading.Thread(target=self._guard, args=(self._infer_loop,), name="perception-infer", daemon=True),
            threading.Thread(target=self._guard, args=(self._finish_loop,), name="perception-finish", daemon=True),
        ]

    # ---- life ---------------------------------------------------------------------------------------------------
    def start(self) -> FramePipeline:
        for t in self._threads:
            t.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        self._intake.close()
        self._slot.close()
        try:
            self._done.put_nowait(None)
        except queue.Full:
            pass
        for t in self._threads:
            t.join(timeout_s)

    def __enter__(self) -> FramePipeline:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def submit(self, frame: Any) -> None:
        """Hand a frame to the pipeline (never blocks). A frame not yet taken by ``prepare`` is superseded."""
        with self._lock:
            self.stats.submitted += 1
        old = self._intake.put(_Job(frame, time.perf_counter()))
        if old is not None:
            self._dropped("superseded", "a newer frame arrived before it was prepared")

    @property
    def alive(self) -> bool:
        """Every stage thread runs (a stage that died of a bug stops the service: its supervisor restarts it)."""
        return all(t.is_alive() for t in self._threads)

    @property
    def idle(self) -> bool:
        """Nothing submitted is still inside (tests and shutdown)."""
        with self._lock:
            s = self.stats
            return s.submitted == s.emitted + s.superseded + sum(s.dropped.values())

    # ---- stages -------------------------------------------------------------------------------------------------
    def _pool_for(self, input_size: int | None) -> queue.Queue[Letterbox]:
        """The letterboxes of one input size (made on its first frame; only the prepare thread makes them)."""
        seg = self.segmenter
        hw = seg.input_hw if not input_size else seg.info.input_hw_for(input_size)
        pool = self._pools.get(hw)
        if pool is None:
            pool = queue.Queue()
            for _ in range(LETTERBOX_POOL):
                pool.put(Letterbox(hw, seg.info.input_dtype))
            self._pools[hw] = pool
        return pool

    def _release(self, lb: Letterbox) -> None:
        self._pools[lb.dst_hw].put(lb)

    def _dropped(self, reason: str, detail: str) -> None:
        with self._lock:
            if reason == "superseded":
                self.stats.superseded += 1
            else:
                self.stats.drop(reason)
        self._on_drop(reason, detail)

    def _guard(self, loop: Callable[[], None]) -> None:
        try:
            loop()
        except Exception:  # a bug in a stage must be loud, not a silently stuck service
            log.exception("perception pipeline stage %s died", threading.current_thread().name)
            raise

    def _prepare_loop(self) -> None:
        while not self._stop.is_set():
            job = self._intake.get(timeout=0.1)
            if job is None:
                continue
            try:
                rgb = self._decode(job.frame)
            except Exception as exc:  # a decoder bug on one frame must not stop the stream
                log.exception("decoding a frame failed")
                self._dropped("handler_error", str(exc))
                continue
            if isinstance(rgb, Rejected):
                self._dropped(rgb.reason, rgb.detail)
                continue
            frame = rgb if isinstance(rgb, Decoded) else Decoded(rgb)
            lb = self._pool_for(frame.input_size).get()  # three per size: one always free here (LETTERBOX_POOL)
            try:
                job.prepared = self.segmenter.prepare(frame.rgb, lb)
            except Exception as exc:
                self._release(lb)
                log.exception("preparing a frame failed")
                self._dropped("inference_error", str(exc))
                continue
            old = self._slot.put(job)
            if old is not None:
                assert old.prepared is not None
                self._release(old.prepared.letterbox)
                self._dropped("superseded", "a newer frame was prepared before inference took it")

    def _infer_loop(self) -> None:
        while not self._stop.is_set():
            job = self._slot.get(timeout=0.1)
            if job is None:
                continue
            assert job.prepared is not None
            try:
                job.inferred = self.segmenter.infer(job.prepared, copy=True)
            except Exception as exc:  # a runtime failure on one frame must not stop the stream
                log.exception("inference failed")
                self._dropped("inference_error", str(exc))
                continue
            finally:
                self._release(job.prepared.letterbox)
            job.prepared = None
            while not self._stop.is_set():
                try:
                    self._done.put(job, timeout=0.1)
                    break
                except queue.Full:
                    continue

    def _finish_loop(self) -> None:
        while not self._stop.is_set():
            try:
                job = self._done.get(timeout=0.1)
            except queue.Empty:
                continue
            if job is None:
                return
            assert job.inferred is not None
            try:
                result = self.segmenter.finish(job.inferred)
                latency_ms = (time.perf_counter() - job.submitted_s) * 1e3
                self._emit(job.frame, result, latency_ms)
            except Exception as exc:
                log.exception("post-processing or publishing a frame failed")
                self._dropped("inference_error", str(exc))
                continue
            with self._lock:
                self.stats.emitted += 1
                self.stats.last_latency_ms = latency_ms
