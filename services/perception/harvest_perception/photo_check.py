"""The real-photo check: does a model trained on our renders find real fruit?

Photos with fruit boxes (or polygons) are resized so that their median labelled fruit has the size the
training fruits have in a training frame, cut into frame-sized overlapping tiles (the model sees each tile as
it saw a training frame), segmented, merged across tiles with NMS, and matched one-to-one to the labels at
box IoU >= 0.5, best score first. Reported: recall and precision at the operating confidence, the whole
precision-recall curve, the best recall at precision >= 0.5, and AP@50.

Labels load from three layouts: our sidecar JSON (``NAME.json``: ``{"width", "height", "boxes": [[x1, y1, x2,
y2], ...]}``, as in ``../shared/real-citrus``), YOLO (``images/`` + ``labels/`` with ``c cx cy w h`` boxes or
``c x1 y1 x2 y2 ...`` polygons, as Roboflow and CVAT export them) and COCO (a json with ``bbox`` or
``segmentation``). Pure numpy/OpenCV around the ONNX segmenter: no torch.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np

from harvest_core.config import Check, Range, check_fields
from harvest_core.errors import ConfigError

from .postprocess import box_iou, nms, weighted_box_fusion
from .segment import Segmenter, SegmentOptions

__all__ = [
    "MISS_REASONS",
    "WIDTH_BINS",
    "LabelledPhoto",
    "PhotoCheckConfig",
    "PhotoCheckResult",
    "TTA_SCALES",
    "load_labelled_photos",
    "match_boxes",
    "recall_by_width",
    "run_photo_check",
]

log = logging.getLogger(__name__)
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".webp")
TTA_SCALES = (0.8, 1.0, 1.25)  # `harvest photo-check --tta`, each also mirrored (docs/real-photo-check.md)


@dataclass
class LabelledPhoto:
    path: Path
    boxes: np.ndarray  # (N, 4) x1 y1 x2 y2 in the photo's pixels


IOU = Range(gt=0, le=1)


@dataclass(frozen=True)
class PhotoCheckConfig:
    # Median fruit width (px) in a training frame of frame_px x frame_px*3/4 (dataset v2: its train split).
    fruit_px: Annotated[float, Range(gt=4)] = 60.0
    frame_w: int = field(default=640, metadata={"help": "training frame width, px (tiles are this large)"})
    frame_h: int = field(default=480, metadata={"help": "training frame height, px"})
    overlap: Annotated[float, Range(ge=0, lt=0.9)] = field(
        default=0.25, metadata={"help": "tile overlap, share of the tile"}
    )
    conf: float = field(default=0.25, metadata={"help": "operating confidence reported as recall / precision"})
    sweep_conf: float = field(default=0.01, metadata={"help": "lowest confidence kept for the PR curve"})
    iou_match: Annotated[float, IOU] = field(default=0.5, metadata={"help": "box IoU that counts as a hit"})
    iou_merge: Annotated[float, IOU] = field(default=0.5, metadata={"help": "NMS IoU across tiles"})
    min_precision: Annotated[float, IOU] = field(
        default=0.5, metadata={"help": "precision floor of 'best recall at P >= ...'"}
    )
    tta_scales: Annotated[tuple[float, ...], Check(bool, "one or more factors"), Range(ge=0.25, le=4)] = field(
        default=(1.0,),
        metadata={
            "help": "test-time augmentation: photo scales, as factors of the fruit-matched one (--tta: 0.8,1,1.25)"
        },
    )
    tta_flip: bool = field(default=False, metadata={"help": "test-time augmentation: also segment each scale mirrored"})
    iou_fuse: Annotated[float, IOU] = field(
        default=0.55, metadata={"help": "box IoU at which the views' detections are fused"}
    )

    def __post_init__(self) -> None:
        check_fields(self)  # frozen: checked here rather than through harvest_core.config.Checked
        if not 0 < self.sweep_conf <= self.conf < 1:
            raise ConfigError("sweep_conf", f"need 0 < sweep_conf <= conf < 1, got {self.sweep_conf}, {self.conf}")


@dataclass
class PhotoCheckResult:
    model: str
    photos: int
    labels: int
    recall: float
    precision: float
    best_recall_at_min_precision: float | None
    ap50: float
    per_photo: list[dict] = field(default_factory=list)
    misses: dict = field(default_factory=dict)  # labels missed at the operating confidence, by reason (MISS_REASONS)
    # labels found by width in the check's frame (WIDTH_BINS x fruit_px): at the operating confidence and at the
    # threshold of the best recall at P >= min_precision
    by_width: list[dict] = field(default_factory=list)
    curve: dict = field(default_factory=dict)  # conf, recall, precision lists
    config: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return asdict(self)


# --- labels ---------------------------------------------------------------------------------------------------
def _poly_box(xy: np.ndarray) -> list[float]:
    return [float(xy[:, 0].min()), float(xy[:, 1].min()), float(xy[:, 0].max()), float(xy[:, 1].max())]


def _image_size(path: Path) -> tuple[int, int]:
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: not a readable image")
    return img.shape[1], img.shape[0]


def _yolo_boxes(label: Path, w: int, h: int) -> np.ndarray:
    boxes = []
    for n, line in enumerate(label.read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        try:
            vals = np.array(parts[1:], float)
        except ValueError as exc:
            raise ValueError(f"{label}:{n}: not numbers: {line[:60]!r}") from exc
        if vals.size == 4:
            cx, cy, bw, bh = vals
            boxes.append([(cx - bw / 2) * w, (cy - bh / 2) * h, (cx + bw / 2) * w, (cy + bh / 2) * h])
        elif vals.size >= 6 and vals.size % 2 == 0:
            boxes.append(_poly_box(vals.reshape(-1, 2) * [w, h]))
        else:
            raise ValueError(f"{label}:{n}: expected 'class cx cy w h' or a polygon, got {len(parts)} fields")
    return np.array(boxes, float).reshape(-1, 4)


def load_labelled_photos(root: Path) -> list[LabelledPhoto]:
    """Photos and fruit boxes from a folder (sidecar JSON or YOLO layout) or a COCO json file."""
    root = Path(root)
    if root.is_file() and root.suffix == ".json":
        return _load_coco(root)
    if not root.is_dir():
        raise FileNotFoundError(f"photo check: {root} is neither a folder nor a COCO json file")
    coco = sorted(root.glob("*.json"))
    coco = [p for p in coco if "annotations" in json.loads(p.read_text() or "{}")]
    if coco:
        return [ph for c in coco for ph in _load_coco(c)]
    images = sorted(p for p in root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    photos = []
    for img in images:
        sidecar = img.with_suffix(".json")
        yolo = Path(str(img.with_suffix(".txt")).replace(f"{Path('/images/')}", f"{Path('/labels/')}"))
        if sidecar.is_file():
            doc = json.loads(sidecar.read_text())
            boxes = np.array(doc.get("boxes", []), float).reshape(-1, 4)
        elif "images" in img.parts and yolo.is_file():
            w, h = _image_size(img)
            boxes = _yolo_boxes(yolo, w, h)
        else:
            continue
        photos.append(LabelledPhoto(img, boxes))
    if not photos:
        raise ValueError(f"photo check: no labelled photos under {root} (sidecar JSON, YOLO or COCO)")
    return photos


def _load_coco(path: Path) -> list[LabelledPhoto]:
    doc = json.loads(path.read_text())
    by_image: dict[int, list[list[float]]] = {}
    for a in doc.get("annotations", []):
        if a.get("bbox"):
            x, y, w, h = a["bbox"]
            box = [x, y, x + w, y + h]
        elif isinstance(a.get("segmentation"), list) and a["segmentation"]:
            box = _poly_box(np.concatenate([np.array(s, float).reshape(-1, 2) for s in a["segmentation"]]))
        else:
            continue
        by_image.setdefault(a["image_id"], []).append(box)
    photos = []
    for img in doc.get("images", []):
        file = Path(img["file_name"])
        for candidate in (path.parent / file, path.parent / "images" / file.name, path.parent / file.name):
            if candidate.is_file():
                photos.append(LabelledPhoto(candidate, np.array(by_image.get(img["id"], []), float).reshape(-1, 4)))
                break
        else:
            log.warning("COCO image %s not found beside %s; skipped", file, path)
    return photos


# --- matching -------------------------------------------------------------------------------------------------
def match_boxes(pred: np.ndarray, scores: np.ndarray, gt: np.ndarray, iou: float) -> np.ndarray:
    """Greedy one-to-one matching, best score first: True where a prediction hits an unmatched label."""
    order = np.argsort(-scores, kind="stable")
    ious = box_iou(pred, gt)
    taken = np.zeros(len(gt), bool)
    hit = np.zeros(len(pred), bool)
    for i in order:
        if not len(gt):
            break
        cand = np.where(~taken & (ious[i] >= iou))[0]
        if cand.size:
            j = cand[np.argmax(ious[i, cand])]
            taken[j] = True
            hit[i] = True
    return hit


MISS_REASONS = ("low_confidence", "part", "larger", "offset", "weak", "none")
# Why a label was missed at the operating confidence, from the detection that overlaps it most:
# low_confidence: a detection at the match IoU exists, scored below the operating confidence;
# part: the nearest detection at the operating confidence lies (>= 80 %) inside the label: a piece of the fruit;
# larger: the label lies (>= 80 %) inside it: several fruits in one box, or a fruit with leaves;
# offset: it overlaps the label (IoU >= 0.1) otherwise; weak: only detections below the operating confidence
# overlap it, none of them at the match IoU; none: no detection at any score overlaps it (IoU >= 0.1).


def miss_reasons(
    pred: np.ndarray, scores: np.ndarray, gt: np.ndarray, matched: np.ndarray, conf: float, iou: float
) -> list[str]:
    """One reason per missed label (``matched`` False), in label order; see :data:`MISS_REASONS`."""
    reasons: list[str] = []
    if not len(gt):
        return reasons
    ious = box_iou(gt, pred)  # (labels, detections)
    op = scores >= conf
    for j in np.where(~matched)[0]:
        row = ious[j]
        if (row[~op] >= iou).any():
            reasons.append("low_confidence")
            continue
        if not op.any() or row[op].max() < 0.1:
            reasons.append("weak" if (row >= 0.1).any() else "none")
            continue
        k = np.where(op)[0][np.argmax(row[op])]
        g, d = gt[j], pred[k]
        inter = max(0.0, min(g[2], d[2]) - max(g[0], d[0])) * max(0.0, min(g[3], d[3]) - max(g[1], d[1]))
        area_g = (g[2] - g[0]) * (g[3] - g[1])
        area_d = (d[2] - d[0]) * (d[3] - d[1])
        if inter >= 0.8 * area_d:
            reasons.append("part")
        elif inter >= 0.8 * area_g:
            reasons.append("larger")
        else:
            reasons.append("offset")
    return reasons


# Bin edges of the label width in the check's frame, in training fruit widths: where a model finds real fruit, the
# small far ones or the large near ones, against the fruit size it was trained at.
WIDTH_BINS = (0.0, 0.6, 0.8, 1.0, 1.3, 1.7, float("inf"))


def recall_by_width(widths_px: np.ndarray, found: np.ndarray, found_at_best: np.ndarray, fruit_px: float) -> list[dict]:
    """Labels and how many were found per WIDTH_BINS bin (``widths_px`` at the check's scale)."""
    rows = []
    for lo, hi in zip(WIDTH_BINS[:-1], WIDTH_BINS[1:], strict=True):
        inside = (widths_px >= lo * fruit_px) & (widths_px < hi * fruit_px)
        rows.append(
            {
                "width_px": [round(lo * fruit_px, 1), None if hi == float("inf") else round(hi * fruit_px, 1)],
                "labels": int(np.count_nonzero(inside)),
                "found": int(np.count_nonzero(found & inside)),
                "found_at_best": int(np.count_nonzero(found_at_best & inside)),
            }
        )
    return rows


def labels_matched(pred: np.ndarray, scores: np.ndarray, gt: np.ndarray, conf: float, iou: float) -> np.ndarray:
    """Which labels the detections at the operating confidence hit (the same greedy matching)."""
    op = scores >= conf
    matched = np.zeros(len(gt), bool)
    if not len(gt) or not op.any():
        return matched
    p, sc = pred[op], scores[op]
    ious = box_iou(p, gt)
    for i in np.argsort(-sc, kind="stable"):
        cand = np.where(~matched & (ious[i] >= iou))[0]
        if cand.size:
            matched[cand[np.argmax(ious[i, cand])]] = True
    return matched


def pr_curve(scores: np.ndarray, hits: np.ndarray, n_labels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    order = np.argsort(-scores, kind="stable")
    tp = np.cumsum(hits[order])
    fp = np.cumsum(~hits[order])
    recall = tp / max(n_labels, 1)
    precision = tp / np.maximum(tp + fp, 1)
    return scores[order], recall, precision


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """101-point interpolated AP (COCO's), the area under the monotone PR envelope."""
    if recall.size == 0:
        return 0.0
    env = np.maximum.accumulate(precision[::-1])[::-1]
    pts = np.linspace(0, 1, 101)
    idx = np.searchsorted(recall, pts, side="left")
    return float(np.mean([env[i] if i < len(env) else 0.0 for i in idx]))


# --- tiling ---------------------------------------------------------------------------------------------------
def tile_origins(length: int, tile: int, overlap: float) -> list[int]:
    if length <= tile:
        return [0]
    step = max(1, int(tile * (1 - overlap)))
    n = math.ceil((length - tile) / step) + 1
    return [min(i * step, length - tile) for i in range(n)]


def detect_tiled(segmenter: Segmenter, rgb: np.ndarray, cfg: PhotoCheckConfig) -> tuple[np.ndarray, np.ndarray]:
    """Boxes and scores over frame-sized tiles of an already-rescaled photo, merged by NMS."""
    h, w = rgb.shape[:2]
    boxes, scores = [], []
    for y0 in tile_origins(h, cfg.frame_h, cfg.overlap):
        for x0 in tile_origins(w, cfg.frame_w, cfg.overlap):
            tile = rgb[y0 : y0 + cfg.frame_h, x0 : x0 + cfg.frame_w]
            th, tw = tile.shape[:2]
            if th < cfg.frame_h or tw < cfg.frame_w:  # pad the photo's edge like the training frames' size
                pad = np.full((cfg.frame_h, cfg.frame_w, 3), 114, np.uint8)
                pad[:th, :tw] = tile
                tile = pad
            for inst in segmenter.segment(np.ascontiguousarray(tile)):
                x1, y1, x2, y2 = inst.box
                # A fruit cut by an inner tile edge is found whole by the neighbouring tile: keep that one.
                edge = 2.0
                cut = (
                    (x0 > 0 and x1 <= edge)
                    or (y0 > 0 and y1 <= edge)
                    or (x0 + cfg.frame_w < w and x2 >= cfg.frame_w - edge)
                    or (y0 + cfg.frame_h < h and y2 >= cfg.frame_h - edge)
                )
                s = inst.score * (0.5 if cut else 1.0)
                boxes.append([min(x1 + x0, w), min(y1 + y0, h), min(x2 + x0, w), min(y2 + y0, h)])
                scores.append(s)
    if not boxes:
        return np.zeros((0, 4)), np.zeros(0)
    merged_boxes, merged_scores = np.array(boxes, float), np.array(scores, float)
    keep = nms(merged_boxes, merged_scores, cfg.iou_merge)
    return merged_boxes[keep], merged_scores[keep]


def detect_views(
    segmenter: Segmenter, rgb: np.ndarray, scale: float, cfg: PhotoCheckConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (in the photo's pixels) and scores of a photo at ``scale`` times each of ``cfg.tta_scales``, mirrored
    too with ``cfg.tta_flip``; more than one view is fused by weighted boxes fusion."""
    views_b, views_s = [], []
    for factor in cfg.tta_scales:
        s = scale * factor
        small = cv2.resize(rgb, None, fx=s, fy=s, interpolation=cv2.INTER_AREA if s < 1 else cv2.INTER_LINEAR)
        for flip in (False, True) if cfg.tta_flip else (False,):
            view = np.ascontiguousarray(small[:, ::-1]) if flip else small
            b, sc = detect_tiled(segmenter, view, cfg)
            if flip and len(b):
                w = view.shape[1]
                b = np.stack([w - b[:, 2], b[:, 1], w - b[:, 0], b[:, 3]], axis=1)
            views_b.append(b / s)
            views_s.append(sc)
    if len(views_b) == 1:
        return views_b[0], views_s[0]
    return weighted_box_fusion(views_b, views_s, cfg.iou_fuse)


def run_photo_check(
    model: str | Path,
    photos: Iterable[LabelledPhoto],
    cfg: PhotoCheckConfig | None = None,
    progress: bool = True,
    overlay_dir: Path | None = None,
    sheet_dir: Path | None = None,
) -> PhotoCheckResult:
    """``sheet_dir``: also write contact sheets of the false positives and of the missed labels at the best
    operating point (:func:`write_sheets`)."""
    cfg = cfg or PhotoCheckConfig()
    photos = list(photos)
    segmenter = Segmenter(model, SegmentOptions(conf=cfg.sweep_conf, max_det=300))
    all_scores, all_hits, per_photo = [], [], []
    all_misses = dict.fromkeys(MISS_REASONS, 0)
    kept: list[tuple[np.ndarray, ...]] = []  # per photo: boxes, scores, labels, label widths at scale, found
    n_labels = 0
    it: Iterable[LabelledPhoto] = photos
    if progress:
        from tqdm import tqdm

        it = tqdm(photos, desc="photo check", unit="photo")
    for ph in it:
        bgr = cv2.imread(str(ph.path))
        if bgr is None:
            raise ValueError(f"{ph.path}: not a readable image")
        gt = ph.boxes
        widths = gt[:, 2] - gt[:, 0] if len(gt) else np.array([cfg.fruit_px])
        scale = cfg.fruit_px / float(np.median(widths))
        boxes, scores = detect_views(segmenter, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), scale, cfg)
        hits = match_boxes(boxes, scores, gt, cfg.iou_match)
        op = scores >= cfg.conf
        tp = int(np.count_nonzero(hits & op))
        found = labels_matched(boxes, scores, gt, cfg.conf, cfg.iou_match)
        reasons = miss_reasons(boxes, scores, gt, found, cfg.conf, cfg.iou_match)
        misses = {r: reasons.count(r) for r in MISS_REASONS}
        for r, n in misses.items():
            all_misses[r] += n
        per_photo.append(
            {
                "photo": ph.path.name,
                "labels": len(gt),
                "scale": round(scale, 4),
                "detections": int(np.count_nonzero(op)),
                "true_positives": tp,
                "recall": tp / max(len(gt), 1),
                "precision": tp / max(int(np.count_nonzero(op)), 1),
                "misses": misses,
            }
        )
        if overlay_dir is not None:
            out = overlay_dir / f"{ph.path.stem}_check.jpg"
            _overlay(bgr, gt, boxes[op], hits[op], out, cfg.conf, cfg.iou_match)
        all_scores.append(scores)
        all_hits.append(hits)
        kept.append((boxes, scores, gt, (gt[:, 2] - gt[:, 0]) * scale, found, hits))
        n_labels += len(gt)
    scores = np.concatenate(all_scores) if all_scores else np.zeros(0)
    hits = np.concatenate(all_hits) if all_hits else np.zeros(0, bool)
    conf, recall, precision = pr_curve(scores, hits, n_labels)
    op = scores >= cfg.conf
    tp = int(np.count_nonzero(hits & op))
    ok = precision >= cfg.min_precision
    best = float(recall[ok].max()) if ok.any() else None
    # the labels found at the best operating point: the lowest threshold at which precision still holds
    best_conf = float(conf[ok][np.argmax(recall[ok])]) if ok.any() else float("inf")
    widths = np.concatenate([k[3] for k in kept]) if kept else np.zeros(0)
    found_op = np.concatenate([k[4] for k in kept]) if kept else np.zeros(0, bool)
    found_best = (
        np.concatenate([labels_matched(b, s, g, best_conf, cfg.iou_match) for b, s, g, *_ in kept])
        if kept
        else np.zeros(0, bool)
    )
    if sheet_dir is not None:
        sheet_conf = best_conf if ok.any() else cfg.conf
        write_sheets(photos, [(k[0], k[1], k[5], k[2]) for k in kept], sheet_conf, cfg.iou_match, sheet_dir)
    # A thinned curve is enough for plots (every 1 % of recall).
    keep = np.unique(np.searchsorted(recall, np.linspace(0, recall[-1] if recall.size else 0, 101)))
    keep = keep[keep < len(recall)]
    return PhotoCheckResult(
        model=str(model),
        photos=len(photos),
        labels=n_labels,
        recall=tp / max(n_labels, 1),
        precision=tp / max(int(np.count_nonzero(op)), 1),
        best_recall_at_min_precision=best,
        ap50=average_precision(recall, precision),
        per_photo=per_photo,
        misses=all_misses,
        by_width=recall_by_width(widths, found_op, found_best, cfg.fruit_px),
        curve={
            "conf": conf[keep].round(4).tolist(),
            "recall": recall[keep].round(4).tolist(),
            "precision": precision[keep].round(4).tolist(),
        },
        config=asdict(cfg),
    )


# The box colours of a photo-check overlay (BGR, as OpenCV writes them) and what each means, drawn as its legend
OVERLAY_COLOURS = {
    "label": ((255, 255, 255), "white: a labelled fruit"),
    "hit": ((0, 200, 0), "green: a detection that matches a label (IoU >= {iou:g})"),
    "false": ((0, 0, 255), "red: a detection that matches no label"),
}


def draw_check_overlay(
    bgr: np.ndarray, gt: np.ndarray, boxes: np.ndarray, hits: np.ndarray, conf: float, iou: float
) -> np.ndarray:
    """The photo with its labels and the detections at confidence ``conf`` boxed, and the legend of the colours."""
    from .offline import draw_legend

    img = bgr.copy()
    for b in gt:
        cv2.rectangle(img, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), OVERLAY_COLOURS["label"][0], 2)
    for b, hit in zip(boxes, hits, strict=True):
        colour = OVERLAY_COLOURS["hit" if hit else "false"][0]
        cv2.rectangle(img, (int(b[0]), int(b[1])), (int(b[2]), int(b[3])), colour, 2)
    entries: list[tuple[tuple[int, int, int] | None, str]] = [
        (c, text.format(iou=iou)) for c, text in OVERLAY_COLOURS.values()
    ]
    entries.append((None, f"detections at confidence >= {conf:g}"))
    return draw_legend(img, entries, avoid=[*map(tuple, gt), *map(tuple, boxes)])


def _overlay(
    bgr: np.ndarray, gt: np.ndarray, boxes: np.ndarray, hits: np.ndarray, out: Path, conf: float, iou: float
) -> None:
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), draw_check_overlay(bgr, gt, boxes, hits, conf, iou))


SHEET_TILE_PX = 112
SHEET_COLS = 10
SHEET_MAX = 80  # crops per sheet: the highest-scored false positives, the misses in photo order


def crop_tile(bgr: np.ndarray, box: np.ndarray, caption: str, color: tuple[int, int, int]) -> np.ndarray:
    """A square crop around ``box`` with half its size of context on each side, resized to SHEET_TILE_PX, the
    box drawn in ``color`` and ``caption`` written along the bottom."""
    h, w = bgr.shape[:2]
    x1, y1, x2, y2 = (float(v) for v in box[:4])
    side = max(x2 - x1, y2 - y1, 4.0) * 2.0
    cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
    sx, sy = int(round(cx - side / 2)), int(round(cy - side / 2))
    n = int(round(side))
    crop = np.full((n, n, 3), 114, np.uint8)  # grey beyond the photo's edge
    ax, ay, bx, by = max(sx, 0), max(sy, 0), min(sx + n, w), min(sy + n, h)
    if bx > ax and by > ay:
        crop[ay - sy : by - sy, ax - sx : bx - sx] = bgr[ay:by, ax:bx]
    f = SHEET_TILE_PX / n
    tile = cv2.resize(crop, (SHEET_TILE_PX, SHEET_TILE_PX), interpolation=cv2.INTER_AREA if f < 1 else cv2.INTER_LINEAR)
    p1 = (int((x1 - sx) * f), int((y1 - sy) * f))
    p2 = (int((x2 - sx) * f), int((y2 - sy) * f))
    cv2.rectangle(tile, p1, p2, color, 1)
    cv2.rectangle(tile, (0, SHEET_TILE_PX - 14), (SHEET_TILE_PX, SHEET_TILE_PX), (0, 0, 0), -1)
    cv2.putText(tile, caption, (2, SHEET_TILE_PX - 3), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (255, 255, 255), 1, cv2.LINE_AA)
    return tile


def contact_sheet(tiles: list[np.ndarray], title: str, cols: int = SHEET_COLS) -> np.ndarray:
    """Tiles in rows of ``cols`` under a title bar (one empty row when there are none)."""
    rows = max(1, math.ceil(len(tiles) / cols))
    t = SHEET_TILE_PX
    sheet = np.full((24 + rows * (t + 2), cols * (t + 2), 3), 255, np.uint8)
    cv2.putText(sheet, title, (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, tile in enumerate(tiles):
        r, c = divmod(i, cols)
        sheet[24 + r * (t + 2) : 24 + r * (t + 2) + t, c * (t + 2) : c * (t + 2) + t] = tile
    return sheet


def write_sheets(
    photos: list[LabelledPhoto],
    per_photo: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    conf: float,
    iou: float,
    out_dir: Path,
) -> tuple[Path, Path]:
    """Two contact sheets at confidence ``conf`` (the best operating point): ``false_positives.jpg``, the
    highest-scored detections that match no label (red; are they unlabelled fruit?), and ``missed.jpg``, the
    labels no detection matches (white). ``per_photo``: (boxes, scores, hits, labels) per photo, in photo
    order. Captions: photo number, score. Reading a sheet tells what no single figure does."""
    fps: list[tuple[float, int, np.ndarray]] = []
    misses: list[tuple[int, np.ndarray]] = []
    for i, (boxes, scores, hits, gt) in enumerate(per_photo):
        for b, s in zip(boxes[(scores >= conf) & ~hits], scores[(scores >= conf) & ~hits], strict=True):
            fps.append((float(s), i, b))
        found = labels_matched(boxes, scores, gt, conf, iou)
        misses += [(i, b) for b in gt[~found]]
    fps.sort(key=lambda x: -x[0])
    shown_fp, shown_miss = fps[:SHEET_MAX], misses[:SHEET_MAX]
    fp_tiles: dict[int, np.ndarray] = {}  # index into shown_fp -> tile: the sheet keeps score order
    miss_tiles: list[np.ndarray] = []
    for i, ph in enumerate(photos):  # one photo in memory at a time
        want_fp = [k for k, (_, j, _) in enumerate(shown_fp) if j == i]
        want_miss = [b for j, b in shown_miss if j == i]
        if not want_fp and not want_miss:
            continue
        bgr = cv2.imread(str(ph.path))
        if bgr is None:
            raise ValueError(f"{ph.path}: not a readable image")
        for k in want_fp:
            fp_tiles[k] = crop_tile(bgr, shown_fp[k][2], f"#{i + 1} {shown_fp[k][0]:.2f}", (0, 0, 255))
        miss_tiles += [crop_tile(bgr, b, f"#{i + 1} miss", (255, 255, 255)) for b in want_miss]
    fp_sorted = [fp_tiles[k] for k in range(len(shown_fp))]
    out_dir.mkdir(parents=True, exist_ok=True)
    fp_path, miss_path = out_dir / "false_positives.jpg", out_dir / "missed.jpg"
    n_fp, n_miss = len(fps), len(misses)
    cv2.imwrite(
        str(fp_path),
        contact_sheet(fp_sorted, f"false positives at conf {conf:.3f}: {min(n_fp, SHEET_MAX)} of {n_fp}, best first"),
    )
    cv2.imwrite(
        str(miss_path),
        contact_sheet(miss_tiles, f"labels missed at conf {conf:.3f}: {min(n_miss, SHEET_MAX)} of {n_miss}"),
    )
    return fp_path, miss_path


# The training fruit width when neither the flags nor the model's card give one: the median fruit box width, in a
# 640x480 frame, of dataset v2's train split (data/citrus-amodal-v2/annotations_train.json), which every packaged
# model was trained on (docs/real-photo-check.md).
DEFAULT_TRAIN_FRUIT_PX = 50.0
_CARD_FRUIT_PX = re.compile(r"^- Training fruit width: (?P<px>[0-9]+(?:\.[0-9]+)?) px", re.MULTILINE)


def card_fruit_px(model: Path) -> float | None:
    """The training fruit width a model's card (``NAME.md`` beside ``NAME.onnx``) states, or None."""
    card = Path(model).with_suffix(".md")
    if not card.is_file():
        return None
    m = _CARD_FRUIT_PX.search(card.read_text(errors="replace"))
    return float(m["px"]) if m else None


def choose_fruit_px(fruit_px: float | None, train_coco: Path | None, models: list[Path]) -> tuple[float, str]:
    """The training fruit width the check scales photos to, and where it came from: ``--fruit-px``, else measured
    from ``--train-coco``, else the first model's card, else :data:`DEFAULT_TRAIN_FRUIT_PX`."""
    if fruit_px is not None:
        return fruit_px, "--fruit-px"
    if train_coco is not None:
        if not Path(train_coco).is_file():
            raise FileNotFoundError(f"--train-coco {train_coco} does not exist")
        return train_fruit_px(train_coco), f"the median fruit of {train_coco}"
    for m in models:
        px = card_fruit_px(m)
        if px is not None:
            return px, f"the model card {Path(m).with_suffix('.md').name}"
    return DEFAULT_TRAIN_FRUIT_PX, "the default (dataset v2's median training fruit; give --fruit-px for another)"


def train_fruit_px(coco_json: Path) -> float:
    """Median amodal box width (px) of the fruits of a dataset split's COCO file."""
    doc = json.loads(Path(coco_json).read_text())
    widths = [a["bbox"][2] for a in doc["annotations"]]
    if not widths:
        raise ValueError(f"{coco_json}: no annotations")
    return float(np.median(widths))


def plot_pr(results: list[PhotoCheckResult], out: Path) -> Path | None:
    """Draw the precision-recall curves to ``out``; None, with a warning, where matplotlib is not installed.

    The plot is an extra: the runtime install (onnxruntime, OpenCV, numpy) runs the whole check and writes the
    figures (photo_check.json / .md) without it, so a missing plotting library must not fail the command.
    """
    try:
        import matplotlib
    except ImportError:
        log.warning(
            "photo-check: %s not drawn: matplotlib is not installed (pip install 'harvest-perception[plot]'); "
            "the figures are in photo_check.json and photo_check.md",
            out.name,
        )
        return None

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 4))
    for r in results:
        ax.plot(r.curve["recall"], r.curve["precision"], label=f"{Path(r.model).stem} (AP50 {r.ap50:.2f})")
        ax.plot([r.recall], [r.precision], "o", color=ax.lines[-1].get_color())
    ax.axhline(0.5, color="grey", lw=0.8, ls="--")
    ax.axvline(0.6, color="grey", lw=0.8, ls="--")
    ax.set(xlabel="recall (IoU 0.5)", ylabel="precision", xlim=(0, 1), ylim=(0, 1.02), title="real-photo check")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
