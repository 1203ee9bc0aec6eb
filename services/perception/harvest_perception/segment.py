"""``Segmenter.segment(rgb) -> list[Instance]``: the whole pipeline on one frame, and its protobuf encoding.

Pure: numpy, OpenCV and onnxruntime; no Zenoh. The service, the offline ``harvest segment`` command, the
benchmark and the tests all use this class.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from harvest.v1 import perception_pb2
from harvest_core.masks import encode_mask

from .model import SegmentationModel
from .postprocess import Detections, MaskDecoder, decode_detections, decode_end2end, probability_to_logit
from .preprocess import Letterbox, LetterboxGeometry

__all__ = [
    "MASK_CODECS",
    "Inferred",
    "Instance",
    "Prepared",
    "SegmentOptions",
    "SegmentResult",
    "Segmenter",
    "Timings",
    "to_message",
]

MASK_CODECS = {"bitpack": perception_pb2.MASK_CODEC_BITPACK, "rle": perception_pb2.MASK_CODEC_RLE}


@dataclass(frozen=True)
class SegmentOptions:
    """Post-processing knobs; the defaults are Ultralytics' predict defaults."""

    conf: float = 0.25
    iou: float = 0.7
    max_det: int = 300
    classes: tuple[int, ...] = ()  # keep only these class ids; empty = all
    agnostic_nms: bool = False
    mask_threshold: float = 0.5  # on sigmoid(logit)


@dataclass
class Instance:
    """One amodal instance in source-frame pixels. ``mask`` covers the box pixels starting at (mask_x, mask_y)."""

    box: tuple[float, float, float, float]  # x_min, y_min, x_max, y_max
    score: float
    class_id: int
    class_name: str
    mask_x: int
    mask_y: int
    mask: np.ndarray  # (h, w) bool

    def full_mask(self, height: int, width: int) -> np.ndarray:
        out = np.zeros((height, width), bool)
        h, w = self.mask.shape
        out[self.mask_y : self.mask_y + h, self.mask_x : self.mask_x + w] = self.mask
        return out

    @property
    def area(self) -> int:
        return int(np.count_nonzero(self.mask))


@dataclass
class Timings:
    preprocess_ms: float = 0.0
    inference_ms: float = 0.0
    postprocess_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        return self.preprocess_ms + self.inference_ms + self.postprocess_ms


@dataclass
class SegmentResult:
    """One frame's instances, stage timings, source size, and the raw kept detections (input-pixel boxes)."""

    instances: list[Instance]
    timings: Timings
    image_hw: tuple[int, int]
    detections: Detections | None = field(repr=False, default=None)


@dataclass
class Prepared:
    """A frame letterboxed into ``letterbox``'s input tensor ``x`` (valid until that letterbox is used again)."""

    x: np.ndarray
    geometry: LetterboxGeometry
    letterbox: Letterbox
    preprocess_ms: float


@dataclass
class Inferred:
    """A frame's raw model outputs, ready for NMS and masks."""

    geometry: LetterboxGeometry
    det_out: np.ndarray
    protos: np.ndarray
    preprocess_ms: float
    inference_ms: float


class Segmenter:
    """Letterbox -> onnxruntime -> NMS -> masks, with buffers reused across frames.

    Not thread-safe: one Segmenter per thread (the input tensor and output buffers are shared across calls).
    """

    def __init__(
        self,
        model: SegmentationModel | str | Path,
        options: SegmentOptions | None = None,
        providers: tuple[str, ...] | list[str] = ("cpu",),
        intra_op_threads: int = 0,
        input_size: int = 0,
    ) -> None:
        if not isinstance(model, SegmentationModel):
            model = SegmentationModel(model, providers=providers, intra_op_threads=intra_op_threads)
        self.model = model
        self.info = model.info
        self.options = options or SegmentOptions()
        # The default letterbox target: the model's own, or (a dynamic-input model) input_size x input_size.
        self.input_hw = self.info.input_hw_for(input_size)
        self._letterboxes: dict[tuple[int, int], Letterbox] = {}
        self._masks: dict[tuple[int, int], MaskDecoder] = {}
        self._classes = np.asarray(self.options.classes, np.int64)
        self._logit_threshold = probability_to_logit(self.options.mask_threshold)

    def _letterbox_for(self, input_size: int | None) -> Letterbox:
        hw = self.input_hw if not input_size else self.info.input_hw_for(input_size)
        lb = self._letterboxes.get(hw)
        if lb is None:
            lb = self._letterboxes[hw] = Letterbox(hw, self.info.input_dtype)
        return lb

    def _mask_decoder(self, proto_hw: tuple[int, int]) -> MaskDecoder:
        dec = self._masks.get(proto_hw)
        if dec is None:
            dec = self._masks[proto_hw] = MaskDecoder(proto_hw)
        return dec

    def segment(self, rgb: np.ndarray, input_size: int | None = None) -> list[Instance]:
        """Amodal instances of one HxWx3 uint8 RGB frame, best score first.

        ``input_size`` letterboxes this frame to ``input_size`` x ``input_size`` instead of the default (a
        dynamic-input model only; :func:`harvest_perception.input_size.choose_input_size` picks it per frame).
        """
        return self.run(rgb, input_size).instances

    def run(self, rgb: np.ndarray, input_size: int | None = None) -> SegmentResult:
        """:meth:`segment` with the timings of each stage."""
        return self.finish(self.infer(self.prepare(rgb, input_size=input_size)))

    # The three stages, for a pipeline that overlaps them (harvest_perception.pipeline): each frame's
    # stages run in order, different frames' stages at once. Thread-safety is the caller's part: ``prepare``
    # into a letterbox no other frame is using (``new_letterbox``), ``infer(..., copy=True)`` so that the next
    # inference does not overwrite the outputs, and ``finish`` from one thread (it reuses the mask buffers).
    def new_letterbox(self) -> Letterbox:
        return Letterbox(self.input_hw, self.info.input_dtype)

    def prepare(self, rgb: np.ndarray, letterbox: Letterbox | None = None, input_size: int | None = None) -> Prepared:
        t0 = time.perf_counter()
        lb = letterbox or self._letterbox_for(input_size)
        x, geometry = lb(rgb)
        return Prepared(x, geometry, lb, (time.perf_counter() - t0) * 1e3)

    def infer(self, prepared: Prepared, copy: bool = False) -> Inferred:
        t0 = time.perf_counter()
        det_out, protos = self.model.run(prepared.x)
        if copy:  # the runtime's output buffers are reused by its next run
            det_out, protos = det_out.copy(), protos.copy()
        return Inferred(prepared.geometry, det_out, protos, prepared.preprocess_ms, (time.perf_counter() - t0) * 1e3)

    def finish(self, inferred: Inferred) -> SegmentResult:
        opt, info = self.options, self.info
        t0 = time.perf_counter()
        det_out, protos, geometry = inferred.det_out, inferred.protos, inferred.geometry
        if info.end2end:
            det = decode_end2end(det_out, opt.conf, opt.max_det, self._classes)
        else:
            det = decode_detections(
                det_out, info.num_classes, opt.conf, opt.iou, opt.max_det, self._classes, opt.agnostic_nms
            )
        boxes = geometry.boxes_to_source(det.boxes.copy())
        src_hw = geometry.src_hw
        masks = self._mask_decoder((int(protos.shape[-2]), int(protos.shape[-1])))
        crops = masks.decode(protos, det.coeffs, boxes, src_hw, self._logit_threshold)
        instances = []
        for i, crop in enumerate(crops):
            if crop is None:  # Ultralytics drops instances whose mask is empty
                continue
            cid = int(det.class_ids[i])
            b = boxes[i]
            instances.append(
                Instance(
                    box=(float(b[0]), float(b[1]), float(b[2]), float(b[3])),
                    score=float(det.scores[i]),
                    class_id=cid,
                    class_name=info.class_name(cid),
                    mask_x=crop[0],
                    mask_y=crop[1],
                    mask=crop[2],
                )
            )
        timings = Timings(inferred.preprocess_ms, inferred.inference_ms, (time.perf_counter() - t0) * 1e3)
        return SegmentResult(instances, timings, src_hw, det)


def to_message(
    instances: list[Instance],
    image_hw: tuple[int, int],
    model_id: str,
    timings: Timings | None = None,
    codec: perception_pb2.MaskCodec = perception_pb2.MASK_CODEC_BITPACK,
    stamp_ns: int = 0,
    seq: int = 0,
    frame_id: str = "",
    robot_id: str = "",
    camera_id: str = "",
    output_seq: int = 0,
) -> perception_pb2.InstanceMasks:
    """Encode instances as ``harvest.v1.InstanceMasks``; each mask is the box crop, bit-packed or RLE."""
    msg = perception_pb2.InstanceMasks(
        camera_id=camera_id, image_width=image_hw[1], image_height=image_hw[0], model_id=model_id, output_seq=output_seq
    )
    msg.header.stamp_ns = stamp_ns
    msg.header.seq = seq
    msg.header.frame_id = frame_id
    msg.header.robot_id = robot_id
    for k, inst in enumerate(instances):
        m = msg.instances.add(instance_id=k, score=inst.score, class_id=inst.class_id, class_name=inst.class_name)
        m.box.x_min, m.box.y_min, m.box.x_max, m.box.y_max = inst.box
        h, w = inst.mask.shape
        m.amodal_mask.CopyFrom(encode_mask(inst.mask, codec, crop=(0, 0, w, h)))
        m.amodal_mask.x, m.amodal_mask.y = inst.mask_x, inst.mask_y
        m.occlusion_ratio = -1.0
    if timings is not None:
        t = msg.timings
        t.preprocess_ms, t.inference_ms, t.postprocess_ms = (
            timings.preprocess_ms,
            timings.inference_ms,
            timings.postprocess_ms,
        )
        t.total_ms = timings.total_ms
    return msg
