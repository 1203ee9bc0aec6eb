"""``harvest run perception``: amodal masks for every frame it can keep up with.

Subscribes ``harvest/<robot>/camera/<camera>/rgbd`` (RgbdFrame, read as a view: the pixels stay in the payload)
into a one-slot newest-wins channel, so when frames come faster than inference the newest is processed and the
others are counted as ``superseded``; nothing queues without bound. With ``pipelined`` (for inference off the
CPU) decoding and letterboxing, inference and post-processing run on three threads over consecutive frames
(``pipeline.py``); health info ``latency_ms_mean_last100`` is arrival to published masks.
Publishes ``harvest/<robot>/perception/masks`` (InstanceMasks: the frame's seq, stamp and frame id, per-instance
box crops bit-packed or RLE, timings). A frame of the wrong size (against its intrinsics, ``expected_width`` x
``expected_height``, ``max_frame_pixels``: checked before any decoding) or one that does not decode is counted
(``wrong_size`` / ``undecodable``), logged (rate-limited) and skipped; one whose decoding ran past
``frame_budget_s`` is abandoned before inference (``over_budget``). Inference and post-processing are bounded by
the input size and ``max_det``. The model loads at start; a file
that does not fit the YOLO-seg layout stops the start with a message saying what was found.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections import deque

import numpy as np

from harvest.v1 import health_pb2
from harvest_core.errors import ConfigError, DecodeError
from harvest_core.frames import RgbdFrameView, decode_depth
from harvest_core.service import ServiceNode, ServiceSpec

from .config import MODEL_HELP, PerceptionConfig, model_not_found
from .errors import ModelLayoutError
from .input_size import InputSizer
from .intake import FrameIntake, Rejected, SeqTracker
from .model import SegmentationModel
from .pipeline import FramePipeline
from .segment import MASK_CODECS, Segmenter, SegmentResult, to_message

__all__ = ["SPEC", "run"]

log = logging.getLogger(__name__)


class _RateLimited:
    """First few, then one in ``every``: a flood of bad frames cannot flood the log."""

    def __init__(self, first: int = 5, every: int = 100) -> None:
        self.first, self.every, self.n = first, every, 0

    def __call__(self, msg: str, *args: object) -> None:
        self.n += 1
        if self.n <= self.first or self.n % self.every == 0:
            log.warning(msg + " (bad frame %d)", *args, self.n)


def build_segmenter(cfg: PerceptionConfig) -> Segmenter:
    path = cfg.model_path
    if not path.is_file():
        raise ConfigError("model", model_not_found(cfg.model))
    if cfg.backend == "auto":  # the fastest path this machine has within the accuracy bound (autoselect.py)
        from .autoselect import select_model

        model, choice = select_model(path, cfg.intra_op_threads, cfg.backend_auto_budget_s, cfg.openvino_device)
        model.selection_info = choice.info()  # shown in health (run() below)
    elif cfg.backend == "openvino":
        from .errors import ModelLoadError
        from .model import OpenVINOModel

        try:
            model = OpenVINOModel(path, cfg.openvino_device, cfg.openvino_precision, cfg.intra_op_threads)
        except ModelLoadError as exc:
            raise ConfigError("backend", str(exc)) from exc
    else:
        model = SegmentationModel(path, providers=cfg.providers, intra_op_threads=cfg.intra_op_threads)
    try:
        segmenter = Segmenter(model, cfg.segment_options(), input_size=cfg.input_size)
    except ModelLayoutError as exc:
        raise ConfigError("input_size", str(exc)) from exc
    if cfg.input_size_from_depth and not model.info.dynamic_input:
        raise ConfigError(
            "input_size_from_depth",
            f"{path.name} has a fixed input; export it with harvest export --dynamic, or set this false",
        )
    if cfg.input_size_from_depth and cfg.min_input_size > segmenter.input_hw[0]:
        raise ConfigError("min_input_size", f"{cfg.min_input_size} is above the input size {segmenter.input_hw[0]}")
    return segmenter


def build_input_sizer(cfg: PerceptionConfig, segmenter: Segmenter) -> InputSizer | None:
    """The per-frame input-size rule, or None when every frame runs at the segmenter's size."""
    if not cfg.input_size_from_depth:
        return None
    return InputSizer(segmenter.input_hw[0], cfg.min_input_size, cfg.max_fruit_input_px, cfg.fruit_diameter_m)


def run(node: ServiceNode, cfg: PerceptionConfig) -> None:
    if cfg.mode == "oracle":
        from .oracle import run_oracle

        run_oracle(node, cfg)
        return
    segmenter = build_segmenter(cfg)
    info = segmenter.info
    node.info.update(
        model_id=info.model_id,
        model_path=info.path,
        model=info.describe(),
        providers=",".join(segmenter.model.active_providers),
        model_precision=info.precision,  # of the file (f32 | f16 | int8); providers names the runtime precision
        pipelined=str(cfg.pipelined).lower(),
        input_size=str(segmenter.input_hw[0]) + (" or less, from the depth" if cfg.input_size_from_depth else ""),
        **getattr(segmenter.model, "selection_info", {}),
    )
    if cfg.camera_ids:  # one service, many cameras: newest frame each, served in turn (multicam.py)
        from .multicam import run_cameras

        run_cameras(node, cfg, segmenter)
        return
    from .cameras import CameraRef
    from .multicam import claim_cameras

    claim_cameras(node.session, [CameraRef(cfg.robot_id, cfg.camera_id)], cfg.robot_id)  # refused if served
    sizer = build_input_sizer(cfg, segmenter)
    codec = MASK_CODECS[cfg.mask_codec]
    expected = (cfg.expected_height, cfg.expected_width) if cfg.expected_width else None
    intake = FrameIntake(expected, cfg.max_frame_pixels, cfg.frame_budget_s)
    seqs = SeqTracker()
    warn_bad = _RateLimited()
    # frames as views: the pixels stay in the received payload (no protobuf copies)
    frames = node.subscriber("rgbd", camera=cfg.camera_id, capacity=1, decoder=RgbdFrameView.parse)
    masks = node.publisher("masks")
    counters = frames.counters
    recent_ms: deque[float] = deque(maxlen=100)  # per frame: in-process latency, arrival to published masks
    inference_ms: deque[float] = deque(maxlen=100)
    output_seq = 0

    def decode(frame) -> np.ndarray | Rejected:
        seqs.update(frame.header.seq)
        return intake.rgb(frame)

    def on_drop(reason: str, detail: str) -> None:
        counters.on_dropped(reason)
        if reason != "superseded":
            warn_bad("dropped %s: %s", reason, detail)

    def emit(frame, result: SegmentResult, latency_ms: float) -> None:
        nonlocal output_seq
        msg = to_message(
            result.instances,
            result.image_hw,
            info.model_id,
            result.timings,
            codec,
            stamp_ns=frame.header.stamp_ns,
            seq=frame.header.seq,
            frame_id=frame.header.frame_id,
            robot_id=cfg.robot_id,
            camera_id=frame.camera_id or cfg.camera_id,
            output_seq=output_seq,
        )
        masks.put(msg)
        output_seq += 1
        counters.on_processed()
        recent_ms.append(latency_ms)
        inference_ms.append(result.timings.inference_ms)
        node.info["latency_ms_mean_last100"] = f"{sum(recent_ms) / len(recent_ms):.1f}"
        node.info["inference_ms_mean_last100"] = f"{sum(inference_ms) / len(inference_ms):.1f}"
        superseded = counters.drop_reasons.get("superseded", 0)
        node.info["frames_lost_upstream"] = str(max(seqs.gap_frames - superseded, 0))
        node.info["source_restarts"] = str(seqs.restarts)

    node.set_state(health_pb2.HEALTH_OK)
    log.info(
        "segmenting %s -> %s with %s (%s)",
        frames.key,
        masks.key,
        info.describe(),
        "pipelined: decode, inference and post-processing overlap" if cfg.pipelined else "one frame at a time",
    )
    if cfg.pipelined:
        with FramePipeline(segmenter, decode, emit, on_drop) as pipeline:
            while not node.stopping:
                if not pipeline.alive:
                    raise RuntimeError("a perception pipeline stage died (see the log above)")
                item = frames.recv(timeout=0.1)
                if item is not None:
                    pipeline.submit(item.message)
        return
    while not node.stopping:
        item = frames.recv(timeout=0.1)
        if item is None:
            continue
        t0 = time.perf_counter()
        try:
            rgb = decode(item.message)
        except Exception:  # a decoder bug on one frame must not stop the stream
            counters.on_dropped("handler_error")
            log.exception("decoding frame seq %d failed", item.message.header.seq)
            continue
        if isinstance(rgb, Rejected):
            on_drop(rgb.reason, rgb.detail)
            continue
        input_size = None
        if sizer is not None:
            try:
                input_size = sizer(decode_depth(item.message), item.message.intrinsics.fx)
                if sizer.chosen[input_size] == 1:
                    log.info(
                        "first frame at input %dx%d (frame seq %d)", input_size, input_size, item.message.header.seq
                    )
            except DecodeError as exc:  # no usable depth: this frame runs at the default size
                warn_bad("frame seq %d: depth unusable for the input size (%s)", item.message.header.seq, exc)
            node.info["input_sizes"] = sizer.summary()
            late = intake.over_budget(item.message, t0)  # decoding and sizing together: one budget per frame
            if late is not None:
                on_drop(late.reason, late.detail)
                continue
        try:
            result = segmenter.run(rgb, input_size)
        except Exception:  # a model/runtime failure on one frame must not stop the stream
            counters.on_dropped("inference_error")
            log.exception("segmentation of frame seq %d failed", item.message.header.seq)
            continue
        emit(item.message, result, (time.perf_counter() - t0) * 1e3)
    if sizer is not None:
        log.info("frames per input size (size:frames): %s", sizer.summary())


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags that are more than one field's value; every other field has its generated flag."""
    g = p.add_argument_group("perception")
    g.add_argument(
        "--oracle",
        action="store_true",
        help="mode=oracle (simulation only): republish the simulator's ground-truth masks instead of the model's",
    )
    g.add_argument("--model", metavar="PATH|ID", help=MODEL_HELP)
    g.add_argument(
        "--provider",
        action="append",
        metavar="NAME",
        help="onnxruntime execution provider, repeatable, in preference order: cpu (default), cuda, tensorrt, "
        "openvino; CPU is always the fallback",
    )


def overrides_from_args(args: argparse.Namespace) -> list[str]:
    out = []
    if getattr(args, "oracle", False):
        out.append("mode=oracle")
    if args.model:
        out.append(f"model={args.model}")
    if args.provider:
        out.append("providers=" + ",".join(args.provider))
    return out


SPEC = ServiceSpec(
    "perception",
    "amodal instance segmentation (YOLO-seg ONNX on onnxruntime) of the RGB-D frame stream",
    PerceptionConfig,
    run,
    add_arguments=add_arguments,
    overrides_from_args=overrides_from_args,
    flag_aliases={"threads": "intra_op_threads", "camera": "camera_id"},
)
