"""From raw YOLO-seg outputs to boxes, scores, classes and per-instance masks, in numpy.

Semantics follow Ultralytics 8.4 so that our results equal ``YOLO(model.onnx).predict(..., retina_masks=True)``:

- ``non_max_suppression``: candidates whose best class score is ``> conf``; one label per box (the best class);
  at most ``max_nms`` candidates by score; NMS per class (unless ``agnostic``; Ultralytics offsets boxes by
  ``class * 7680``, OpenCV's batched NMS does the same), suppressing a box whose IoU with a kept one is ``> iou``;
  at most ``max_det`` kept.
- masks as ``process_mask_native`` (the ``retina_masks=True`` path, the one whose masks are in the source frame):
  logits = coefficients x prototypes; bilinear upsampling of the prototypes by 1, 2 or 4 (the smallest factor that
  puts the letterbox padding on whole pixels); crop the padding; bilinear resize to the source frame; threshold
  at ``logit > 0`` (sigmoid > 0.5); keep pixels with ``x1 <= col < x2`` and ``y1 <= row < y2`` of the source box;
  drop instances whose mask is empty.

Both bilinear steps are linear and separable, so we fold them into one operator per axis (``R_y``: frame rows x
prototype rows, at most 4 taps a row; ``R_x`` likewise) and evaluate ``R_y[rows] (c . P[patch]) R_x[cols]^T`` only
on the box's pixels and the prototype patch they depend on. No full-frame float image is ever made.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = [
    "Detections",
    "MaskDecoder",
    "box_iou",
    "decode_detections",
    "decode_end2end",
    "nms",
    "probability_to_logit",
    "weighted_box_fusion",
]


@dataclass
class Detections:
    """Kept detections, best first. Boxes are xyxy in model-input pixels until mapped to the source frame."""

    boxes: np.ndarray  # (N, 4) float32
    scores: np.ndarray  # (N,) float32
    class_ids: np.ndarray  # (N,) int64
    coeffs: np.ndarray  # (N, nm) float32

    def __len__(self) -> int:
        return int(self.scores.shape[0])

    @classmethod
    def empty(cls, nm: int) -> Detections:
        return cls(
            np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64), np.zeros((0, nm), np.float32)
        )


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, class_ids: np.ndarray | None = None) -> np.ndarray:
    """Greedy NMS, best first; a box whose IoU with a kept one is ``> iou_threshold`` is suppressed.

    OpenCV's ``NMSBoxes`` (``NMSBoxesBatched`` per class when ``class_ids`` is given) has torchvision's semantics
    (score-sorted greedy, strict ``>``), computed in double precision; scores must be > 0 (they are: > conf >= 0).
    """
    if boxes.shape[0] == 0:
        return np.zeros(0, np.int64)
    xywh = np.empty_like(boxes, dtype=np.float64)
    xywh[:, :2] = boxes[:, :2]
    xywh[:, 2:] = boxes[:, 2:] - boxes[:, :2]
    if class_ids is None:
        # OpenCV takes arrays where its stubs say sequences (a list copy of each box would cost the hot path)
        keep = cv2.dnn.NMSBoxes(xywh, scores, 0.0, iou_threshold)  # type: ignore[arg-type]
    else:
        ids = class_ids.astype(np.int32)
        keep = cv2.dnn.NMSBoxesBatched(xywh, scores, ids, 0.0, iou_threshold)  # type: ignore[arg-type]
    return np.asarray(keep, np.int64).reshape(-1)


def weighted_box_fusion(
    boxes_per_view: list[np.ndarray], scores_per_view: list[np.ndarray], iou_threshold: float = 0.55
) -> tuple[np.ndarray, np.ndarray]:
    """Fuse the detections of several views of one image (test-time augmentation), as weighted boxes fusion.

    Boxes are visited best score first; each joins the fused box it overlaps most at IoU >= ``iou_threshold``
    unless its view already gave that one a box, else it starts a new one. A fused box is the score-weighted mean
    of its members and scores the sum of their scores over the number of views: a fruit every view finds keeps its
    score, one that a single view reports is divided by the view count. (ensemble-boxes implements the same, but
    would bring numba and pandas into the service's install for twenty lines.)
    """
    n_views = len(boxes_per_view)
    if n_views == 0 or sum(len(s) for s in scores_per_view) == 0:
        return np.zeros((0, 4)), np.zeros(0)
    boxes = np.concatenate([np.asarray(b, float).reshape(-1, 4) for b in boxes_per_view])
    scores = np.concatenate([np.asarray(s, float).reshape(-1) for s in scores_per_view])
    views = np.concatenate([np.full(len(s), i) for i, s in enumerate(scores_per_view)])
    fused = np.zeros((len(scores), 4))  # running fused boxes, the first n_fused rows in use
    weight = np.zeros(len(scores))  # sum of member scores = sum of weights
    weighted = np.zeros((len(scores), 4))  # sum of score * box
    seen = np.zeros((len(scores), n_views), bool)
    n_fused = 0
    for i in np.argsort(-scores, kind="stable"):
        j = -1
        if n_fused:
            iou = box_iou(boxes[i : i + 1], fused[:n_fused])[0]
            iou[seen[:n_fused, views[i]]] = -1.0
            k = int(np.argmax(iou))
            if iou[k] >= iou_threshold:
                j = k
        if j < 0:
            j, n_fused = n_fused, n_fused + 1
        weight[j] += scores[i]
        weighted[j] += scores[i] * boxes[i]
        seen[j, views[i]] = True
        fused[j] = weighted[j] / weight[j] if weight[j] > 0 else boxes[i]  # a zero score weighs nothing
    return fused[:n_fused], weight[:n_fused] / n_views


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix of (N, 4) and (M, 4) x1 y1 x2 y2 boxes."""
    if a.size == 0 or b.size == 0:
        return np.zeros((len(a), len(b)))
    x1 = np.maximum(a[:, None, 0], b[None, :, 0])
    y1 = np.maximum(a[:, None, 1], b[None, :, 1])
    x2 = np.minimum(a[:, None, 2], b[None, :, 2])
    y2 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    area = lambda r: (r[:, 2] - r[:, 0]) * (r[:, 3] - r[:, 1])  # noqa: E731
    return inter / (area(a)[:, None] + area(b)[None, :] - inter + 1e-12)


def decode_detections(
    det: np.ndarray,
    num_classes: int,
    conf: float,
    iou: float,
    max_det: int = 300,
    classes: np.ndarray | None = None,
    agnostic: bool = False,
    max_nms: int = 30000,
) -> Detections:
    """Confidence filter + NMS on ``det`` = output0 without batch, ``[4 + nc + nm, anchors]``."""
    nc = num_classes
    nm = det.shape[0] - 4 - nc
    cls_scores = det[4 : 4 + nc]
    best = cls_scores[0] if nc == 1 else cls_scores.max(axis=0)
    cand = np.flatnonzero(best > conf)
    if cand.size == 0:
        return Detections.empty(nm)
    x = det[:, cand].T  # (n, C), the only copy: candidates only
    if nc == 1:
        scores = x[:, 4].copy()
        class_ids = np.zeros(cand.size, np.int64)
    else:
        class_ids = x[:, 4 : 4 + nc].argmax(axis=1)
        scores = x[np.arange(cand.size), 4 + class_ids]
    if classes is not None and classes.size:
        keep = np.isin(class_ids, classes)
        x, scores, class_ids = x[keep], scores[keep], class_ids[keep]
    if scores.size > max_nms:
        top = np.argsort(-scores, kind="stable")[:max_nms]
        x, scores, class_ids = x[top], scores[top], class_ids[top]
    boxes = np.empty((scores.size, 4), np.float32)
    half_wh = x[:, 2:4] / 2
    boxes[:, :2] = x[:, :2] - half_wh
    boxes[:, 2:] = x[:, :2] + half_wh
    keep = nms(boxes, scores, iou, None if agnostic or nc == 1 else class_ids)
    keep = keep[:max_det]
    return Detections(boxes[keep], scores[keep], class_ids[keep], np.ascontiguousarray(x[keep, 4 + nc :]))


def decode_end2end(det: np.ndarray, conf: float, max_det: int = 300, classes: np.ndarray | None = None) -> Detections:
    """An end-to-end model's output0 without batch, ``[K, 6 + nm]`` rows of x1 y1 x2 y2 score class coeffs."""
    keep = det[:, 4] > conf
    if classes is not None and classes.size:
        keep &= np.isin(det[:, 5].astype(np.int64), classes)
    x = det[np.flatnonzero(keep)[:max_det]]
    return Detections(
        np.ascontiguousarray(x[:, :4]), x[:, 4].copy(), x[:, 5].astype(np.int64), np.ascontiguousarray(x[:, 6:])
    )


def probability_to_logit(p: float) -> float:
    """The logit threshold equivalent to ``sigmoid(logit) > p``."""
    return math.log(p / (1.0 - p))


def _bilinear_matrix(
    in_size: int, out_size: int, scale: float, offset: int = 0, full_in: int | None = None
) -> np.ndarray:
    """``out x full_in`` matrix of PyTorch's bilinear resize (align_corners=False) of ``in_size`` samples starting
    at ``offset`` of a ``full_in``-long axis: ``src = scale * (dst + 0.5) - 0.5``, clamped at 0, edge-replicated."""
    full_in = in_size if full_in is None else full_in
    m = np.zeros((out_size, full_in), np.float64)
    src = np.maximum(scale * (np.arange(out_size, dtype=np.float64) + 0.5) - 0.5, 0.0)
    i0 = np.floor(src).astype(np.int64)
    i0 = np.minimum(i0, in_size - 1)
    i1 = np.minimum(i0 + 1, in_size - 1)
    l1 = src - i0
    rows = np.arange(out_size)
    np.add.at(m, (rows, i0 + offset), 1.0 - l1)
    np.add.at(m, (rows, i1 + offset), l1)
    return m


def upsample_operator(proto_len: int, src_len: int, f: int, top: int, content: int) -> np.ndarray:
    """The ``src_len x proto_len`` operator: upsample by ``f``, crop ``[top, top + content)``, resize to ``src_len``."""
    up = _bilinear_matrix(proto_len, proto_len * f, 1.0 / f) if f > 1 else np.eye(proto_len)
    if content == src_len and top == 0 and proto_len * f == src_len:
        return up
    down = _bilinear_matrix(content, src_len, content / src_len, offset=top, full_in=proto_len * f)
    return down @ up


@dataclass(frozen=True)
class _Axis:
    """One axis of the folded upsampling operator and, per frame pixel, the prototype range it depends on."""

    dense: np.ndarray  # (n, m) float32
    lo: np.ndarray  # (n,) first prototype index with a non-zero weight
    hi: np.ndarray  # (n,) last + 1

    @classmethod
    def from_dense(cls, op: np.ndarray) -> _Axis:
        nz = op != 0
        lo = nz.argmax(axis=1)
        hi = op.shape[1] - nz[:, ::-1].argmax(axis=1)
        return cls(op.astype(np.float32), lo, hi)


class MaskDecoder:
    """Instance masks in the source frame, one boolean crop per instance (the pixels of its box)."""

    def __init__(self, proto_hw: tuple[int, int]) -> None:
        self.proto_hw = proto_hw
        self._ops: dict[tuple[int, int], tuple[_Axis, _Axis]] = {}

    def operators(self, src_hw: tuple[int, int]) -> tuple[_Axis, _Axis]:
        ops = self._ops.get(src_hw)
        if ops is None:
            ops = self._ops[src_hw] = self._build(src_hw)
        return ops

    def _build(self, src_hw: tuple[int, int]) -> tuple[_Axis, _Axis]:
        # Mirrors ultralytics.utils.ops.process_mask_native + scale_masks (ratio_pad=None, padding=True).
        mh, mw = self.proto_hw
        h, w = src_hw
        gain = min(4 * mh / h, 4 * mw / w)
        pad = (4 * mh - max(round(h * gain), 1)) | (4 * mw - max(round(w * gain), 1))
        f = 4 // math.gcd(4, pad | pad // 2)
        im1_h, im1_w = f * mh, f * mw
        if (im1_h, im1_w) == (h, w):
            top = left = 0
            ch, cw = h, w
        else:
            g = min(im1_h / h, im1_w / w)
            pad_w, pad_h = (im1_w - max(round(w * g), 1)) / 2, (im1_h - max(round(h * g), 1)) / 2
            top, left = round(pad_h - 0.1), round(pad_w - 0.1)
            ch, cw = max(round(h * g), 1), max(round(w * g), 1)
        return _Axis.from_dense(upsample_operator(mh, h, f, top, ch)), _Axis.from_dense(
            upsample_operator(mw, w, f, left, cw)
        )

    @staticmethod
    def box_pixels(box: np.ndarray, src_hw: tuple[int, int]) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) pixel range (end exclusive) of the pixels with ``x1 <= col < x2``, ``y1 <= row < y2``."""
        h, w = src_hw
        x0, y0 = max(math.ceil(box[0]), 0), max(math.ceil(box[1]), 0)
        x1, y1 = min(math.ceil(box[2]), w), min(math.ceil(box[3]), h)
        return x0, y0, x1, y1

    def decode(
        self,
        protos: np.ndarray,
        coeffs: np.ndarray,
        boxes: np.ndarray,
        src_hw: tuple[int, int],
        logit_threshold: float = 0.0,
    ) -> list[tuple[int, int, np.ndarray] | None]:
        """For each instance, ``(x0, y0, crop)`` with ``crop`` the bool mask over its box pixels, or None if empty.

        ``protos`` is ``[nm, mh, mw]``; ``boxes`` are xyxy in source pixels (already clipped to the frame).
        """
        ay, ax = self.operators((int(src_hw[0]), int(src_hw[1])))
        out: list[tuple[int, int, np.ndarray] | None] = []
        for coeff, box in zip(coeffs, boxes, strict=True):
            x0, y0, x1, y1 = self.box_pixels(box, src_hw)
            if x1 <= x0 or y1 <= y0:
                out.append(None)
                continue
            crop = _box_mask(protos, coeff, ay, ax, y0, y1, x0, x1, logit_threshold)
            out.append((x0, y0, crop) if crop.any() else None)
        return out


def _box_mask(
    protos: np.ndarray, coeff: np.ndarray, ay: _Axis, ax: _Axis, y0: int, y1: int, x0: int, x1: int, thr: float
) -> np.ndarray:
    """``(R_y[y0:y1] (c . P) R_x[x0:x1]^T) > thr`` on the prototype patch the box depends on."""
    nm = protos.shape[0]
    py0, py1 = int(ay.lo[y0]), int(ay.hi[y1 - 1])
    px0, px1 = int(ax.lo[x0]), int(ax.hi[x1 - 1])
    # cv2.gemm, not numpy's matmul: single-threaded and predictable beside onnxruntime's threads (OpenBLAS threading
    # on these small products is 10-20x slower on a loaded CPU); measured faster than a banded 4-tap pass too.
    patch = _gemm(coeff[None], protos[:, py0:py1, px0:px1].reshape(nm, -1))
    patch = patch.reshape(py1 - py0, px1 - px0)
    rows = _gemm(ay.dense[y0:y1, py0:py1], patch)
    logits = _gemm(rows, ax.dense[x0:x1, px0:px1], cv2.GEMM_2_T)
    return logits > thr


def _gemm(a: np.ndarray, b: np.ndarray, flags: int = 0) -> np.ndarray:
    """``a @ b`` (``a @ b.T`` with ``cv2.GEMM_2_T``) by OpenCV, with no added matrix."""
    # OpenCV takes src3=None (no C term) where its stubs want a matrix
    return np.asarray(cv2.gemm(a, b, 1.0, None, 0.0, flags=flags))  # type: ignore[call-overload]
