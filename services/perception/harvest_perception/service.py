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

from harvest.v1 import health_pb2
from harvest_core.errors import ConfigError
from harvest_core.frames import RgbdFrameView
from harvest_core.ratelog import RateLimitedLog
from harvest_core.service import ServiceNode, ServiceSpec

from .config import MODEL_HELP, PerceptionConfig, model_not_found
from .errors import ModelLayoutError
from .input_size import InputSizer
from .intake import FrameIntake
from .model import SegmentationModel
from .pipeline import FramePipeline
from .processor import FrameProcessor
from .segment import MASK_CODECS, Segmenter

__all__ = ["SPEC", "PerceptionNode", "run"]

log = logging.getLogger(__name__)


def build_segmenter(cfg: PerceptionConfig) -> Segmenter:
    path = cfg.model_path
    if not path.is_file():
        raise ConfigError("model", model_not_found(cfg.model))
    model: SegmentationModel | OpenVINOModel
    if cfg.backend == "auto":  # the fastest path this machine has within the accuracy bound (autoselect.py)
        from .autoselect import select_model

        chosen, choice = select_model(path, cfg.intra_op_threads, cfg.backend_auto_budget_s, cfg.openvino_device)
        chosen.selection_info = choice.info()  # shown in health (PerceptionNode)
        model = chosen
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


class PerceptionNode:
    """The Zenoh side of perception: the model and the frame processor are built here, frames come from one
    subscription (:meth:`_declare`) and run through :class:`~harvest_perception.processor.FrameProcessor`, one
    at a time or pipelined."""

    def __init__(self, node: ServiceNode, cfg: PerceptionConfig) -> None:
        self.node, self.cfg = node, cfg
        self.segmenter = build_segmenter(cfg)
        info = self.segmenter.info
        node.info.update(
            model_id=info.model_id,
            model_path=info.path,
            model=info.describe(),
            providers=",".join(self.segmenter.model.active_providers),
            model_precision=info.precision,  # of the file (f32 | f16 | int8); providers names the runtime precision
            pipelined=str(cfg.pipelined).lower(),
            input_size=str(self.segmenter.input_hw[0])
            + (" or less, from the depth" if cfg.input_size_from_depth else ""),
            **getattr(self.segmenter.model, "selection_info", {}),
        )
        if cfg.camera_ids:  # one service, many cameras: newest frame each, served in turn (multicam.py)
            return
        from .cameras import CameraRef
        from .multicam import claim_cameras

        # refused at start when another perception service serves this camera already
        self._claims = claim_cameras(node.session, [CameraRef(cfg.robot_id, cfg.camera_id)], cfg.robot_id)
        self._declare()
        expected = (cfg.expected_height, cfg.expected_width) if cfg.expected_width else None
        self.processor = FrameProcessor(
            self.segmenter,
            FrameIntake(expected, cfg.max_frame_pixels, cfg.frame_budget_s),
            self.frames.counters,
            self.masks.put,
            robot_id=cfg.robot_id,
            camera_id=cfg.camera_id,
            codec=MASK_CODECS[cfg.mask_codec],
            sizer=build_input_sizer(cfg, self.segmenter),
            info=node.info,
            warn=RateLimitedLog(logger=log, what="bad frame"),
        )

    def _declare(self) -> None:
        """Every subscription and publisher of the node."""
        # frames as views: the pixels stay in the received payload (no protobuf copies)
        self.frames = self.node.subscriber("rgbd", camera=self.cfg.camera_id, capacity=1, decoder=RgbdFrameView.parse)
        self.masks = self.node.publisher("masks")

    def run(self) -> None:
        if self.cfg.camera_ids:
            from .multicam import run_cameras

            run_cameras(self.node, self.cfg, self.segmenter)
            return
        self.node.set_state(health_pb2.HEALTH_OK)
        log.info(
            "segmenting %s -> %s with %s (%s)",
            self.frames.key,
            self.masks.key,
            self.segmenter.info.describe(),
            "pipelined: decode, inference and post-processing overlap" if self.cfg.pipelined else "one frame at a time",
        )
        if self.cfg.pipelined:
            self._run_pipelined()
        else:
            self._run_sequential()
        if self.processor.sizer is not None:
            log.info("frames per input size (size:frames): %s", self.processor.sizer.summary())

    def _run_pipelined(self) -> None:
        p = self.processor
        with FramePipeline(self.segmenter, p.decode, p.emit, p.drop) as pipeline:
            while not self.node.stopping:
                if not pipeline.alive:
                    raise RuntimeError("a perception pipeline stage died (see the log above)")
                item = self.frames.recv(timeout=0.1)
                if item is not None:
                    pipeline.submit(item.message)

    def _run_sequential(self) -> None:
        while not self.node.stopping:
            item = self.frames.recv(timeout=0.1)
            if item is not None:
                self.processor.process(item.message)


def run(node: ServiceNode, cfg: PerceptionConfig) -> None:
    if cfg.mode == "oracle":
        from .oracle import run_oracle

        run_oracle(node, cfg)
        return
    PerceptionNode(node, cfg).run()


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
