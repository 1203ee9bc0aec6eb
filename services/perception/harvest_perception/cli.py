"""``harvest segment IMAGE|DIR [--model PATH|ID]`` (offline segmentation to overlay PNGs and COCO JSON) and
``harvest photo-check``."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from .config import DEFAULT_MODEL

__all__ = ["photo_check_command", "register_photo_check", "register_segment", "segment_command"]

log = logging.getLogger(__name__)

# PerceptionConfig fields that only the Zenoh service uses: `harvest segment` has no flags for them
SERVICE_ONLY_FIELDS = frozenset(
    {
        "robot_id",
        "log_level",
        "health_period_s",
        "router_wait_s",
        "mode",
        "oracle_wait_s",
        "camera_id",
        "camera_ids",
        "max_cameras",
    }
    | {"expected_width", "expected_height", "mask_codec"}
)

DESCRIPTION = """\
Segment images offline with the same pipeline as the service and write, into --out:
  <image stem>.png   the image with each instance's amodal mask, contour, box and score drawn on it, and a
                     legend (in a free corner): one colour per instance, the tint is the amodal mask (hidden part too)
  masks.json         COCO results: images, categories (from the model's class names) and one annotation per
                     instance (uncompressed RLE segmentation, bbox [x, y, w, h], score, area)
IMAGE|DIR is an image file or a folder (searched for .jpg/.jpeg/.png/.bmp, add --recursive for subfolders).
--model takes an ONNX path or a packaged model id (gda-yolo11n, yolo11n, ...); the default is the packaged model.
"""


def register_segment(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "segment",
        help="segment images offline: overlay PNGs and COCO JSON masks",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("source", metavar="IMAGE|DIR", type=Path, help="an image or a folder of images")
    p.add_argument("-o", "--out", type=Path, default=Path("runs/segment"), help="output folder (default runs/segment)")
    p.add_argument("-c", "--config", metavar="FILE.toml", help="a perception service config (its [perception] table)")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a config field")
    p.add_argument("--recursive", action="store_true", help="search DIR recursively")
    p.add_argument("--no-overlay", action="store_true", help="write masks.json only")
    from harvest_core.config import add_config_arguments

    from .config import PerceptionConfig

    # The model fields of the service's own config, so that offline segmentation runs as the deployed service
    add_config_arguments(
        p,
        PerceptionConfig,
        {"threads": "intra_op_threads", "provider": "providers"},
        exclude=SERVICE_ONLY_FIELDS,
        title="PerceptionConfig fields",
        description="defaults < --config FILE.toml < HARVEST_PERCEPTION__<FIELD> < --set < flags",
    )
    p.set_defaults(func=segment_command)


def segment_command(args: argparse.Namespace) -> int:
    from harvest_core.config import load_config, overrides_from_flags
    from harvest_core.errors import ConfigError

    from .config import PerceptionConfig
    from .offline import find_images, segment_images
    from .service import build_segmenter

    try:
        cfg = load_config(PerceptionConfig, "perception", args.config, [*args.set, *overrides_from_flags(args)])
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    images = find_images(args.source, args.recursive)
    if not images:
        log.error("no images found at %s", args.source)
        return 2
    segmenter = build_segmenter(cfg)
    if cfg.input_size_from_depth:
        log.warning(
            "images carry no depth: input_size_from_depth is ignored, every image runs at %d", segmenter.input_hw[0]
        )
    summary = segment_images(segmenter, images, args.out, overlays=not args.no_overlay)
    print(
        f"{summary.images} images, {summary.instances} instances, "
        f"{summary.mean_ms:.1f} ms/image -> {summary.coco_path}"
        + ("" if args.no_overlay else f" and overlays in {args.out}")
    )
    return 0 if summary.failed == 0 else 1


PHOTO_CHECK_DESCRIPTION = """\
The real-photo check: box recall and precision (IoU 0.5) of one or more ONNX models on photos with fruit boxes.
Each photo is resized so that its median labelled fruit is as wide as the training fruits are in a training
frame, cut into overlapping frame-sized tiles, segmented, and merged across tiles with NMS (with --tta, at three
scales and mirrored, the views fused by weighted boxes fusion). The training fruit width is --fruit-px, else the
median of --train-coco (a dataset's COCO file), else the first model's card (its "Training fruit width" line:
50 px for every packaged model), else 50 px (dataset v2's median training fruit); the report says which.
Labels: NAME.json sidecars ({"width", "height", "boxes": [[x1, y1, x2, y2], ...]}, as ../shared/real-citrus), a
YOLO folder (images/ + labels/, boxes or polygons: Roboflow and CVAT exports) or a COCO json. Writes
--out/photo_check.json, photo_check.md and photo_check_pr.png (with --overlays, one annotated JPEG per photo, with
its legend: white labels, green detections that match a label, red ones that match none; with --sheets, contact
sheets of the false positives and the missed labels at the best operating point, per model).
"""


def register_photo_check(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "photo-check",
        help="real-photo check: box recall/precision of ONNX models on labelled photos (tiled, fruit-size matched)",
        description=PHOTO_CHECK_DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("photos", type=Path, help="folder of photos with labels, or a COCO json file")
    p.add_argument(
        "--model",
        action="append",
        metavar="PATH|ID",
        help=f"ONNX file or packaged model id, repeatable (default: the packaged {DEFAULT_MODEL.removesuffix('.onnx')})",
    )
    p.add_argument(
        "--fruit-px",
        type=float,
        default=None,
        help="training fruit width in a 640x480 frame, px (default: from the model's card, else 50)",
    )
    p.add_argument(
        "--train-coco",
        type=Path,
        default=None,
        help="measure --fruit-px as the median fruit width of this COCO file, e.g. "
        "data/citrus-amodal-v2/annotations_train.json",
    )
    p.add_argument("-o", "--out", type=Path, default=Path("runs/photo-check"), help="output folder")
    p.add_argument("--overlays", action="store_true", help="also write one annotated JPEG per photo")
    p.add_argument(
        "--sheets",
        action="store_true",
        help="also write OUT/MODEL/false_positives.jpg and missed.jpg: crops of the highest-scored false positives "
        "and of the missed labels at the best recall at P >= min_precision (are the 'false' ones unlabelled fruit?)",
    )
    from .photo_check import TTA_SCALES, PhotoCheckConfig

    scales = ",".join(f"{f:g}" for f in TTA_SCALES)
    p.add_argument(
        "--tta",
        action="store_true",
        help=f"test-time augmentation: segment each photo at {scales} times its scale, mirrored too, and fuse the "
        f"{2 * len(TTA_SCALES)} views by weighted boxes fusion (as many times the work; same as --tta-scales {scales} "
        "--tta-flip)",
    )
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a config field")
    from harvest_core.config import add_config_arguments

    add_config_arguments(
        p,
        PhotoCheckConfig,
        exclude={"fruit_px"},
        title="PhotoCheckConfig fields",
        description="defaults < HARVEST_PHOTO_CHECK__<FIELD> < --set < flags",
    )
    p.set_defaults(func=photo_check_command)


def photo_check_command(args: argparse.Namespace) -> int:
    import json

    from harvest_core.config import load_config, overrides_from_flags
    from harvest_core.errors import ConfigError

    from .config import model_not_found, resolve_model_path
    from .photo_check import (
        MISS_REASONS,
        TTA_SCALES,
        PhotoCheckConfig,
        choose_fruit_px,
        load_labelled_photos,
        plot_pr,
        run_photo_check,
    )

    models = [resolve_model_path(m) for m in (args.model or [""])]
    for given, path in zip(args.model or [""], models, strict=True):
        if not path.is_file():
            log.error("photo-check: --model: %s", model_not_found(given))
            return 2
    try:
        fruit_px, fruit_px_from = choose_fruit_px(args.fruit_px, args.train_coco, models)
        log.info("training fruit width %.1f px, from %s", fruit_px, fruit_px_from)
        tta = [f"tta_scales={','.join(f'{f:g}' for f in TTA_SCALES)}", "tta_flip=true"] if args.tta else []
        overrides = [*tta, *args.set, *overrides_from_flags(args), f"fruit_px={fruit_px}"]
        cfg = load_config(PhotoCheckConfig, "photo_check", None, overrides)
        photos = load_labelled_photos(args.photos)
    except (ValueError, FileNotFoundError, ConfigError) as exc:
        log.error("photo-check: %s", exc)
        return 2
    results = []
    for m in models:
        results.append(
            run_photo_check(
                str(m),
                photos,
                cfg,
                progress=not args.no_progress,
                overlay_dir=args.out / m.stem if args.overlays else None,
                sheet_dir=args.out / m.stem if args.sheets else None,
            )
        )
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "photo_check.json").write_text(json.dumps([r.to_json() for r in results], indent=2))
    lines = [
        f"Real-photo check: {len(photos)} photos, {results[0].labels} labelled fruits, training fruit width "
        f"{fruit_px:.1f} px in a 640x480 frame ({fruit_px_from}), operating confidence {cfg.conf}, box IoU >= {cfg.iou_match}"
        + (
            f"; test-time augmentation: scales {', '.join(f'{f:g}' for f in cfg.tta_scales)}"
            f"{', mirrored' if cfg.tta_flip else ''}, fused at IoU {cfg.iou_fuse}."
            if len(cfg.tta_scales) > 1 or cfg.tta_flip
            else "."
        ),
        "",
        "| model | recall | precision | best recall at P >= 0.5 | AP@50 |",
        "|---|---|---|---|---|",
    ]
    for r in results:
        best = "-" if r.best_recall_at_min_precision is None else f"{r.best_recall_at_min_precision:.3f}"
        lines.append(f"| {Path(r.model).name} | {r.recall:.3f} | {r.precision:.3f} | {best} | {r.ap50:.3f} |")
    lines += [
        "",
        f"Labels missed at confidence {cfg.conf}, by the detection nearest to each: low confidence (one at IoU >= "
        f"{cfg.iou_match} scored lower), part (a detection inside the label), larger (the label inside a "
        "detection), offset (overlapping otherwise), weak (only lower-scored detections overlap it, below that IoU), "
        "none (nothing near at any score).",
        "",
        "| model | missed | " + " | ".join(r.replace("_", " ") for r in MISS_REASONS) + " |",
        "|---|---|" + "---|" * len(MISS_REASONS),
    ]
    for r in results:
        counts = [r.misses.get(k, 0) for k in MISS_REASONS]
        lines.append(f"| {Path(r.model).name} | {sum(counts)} | " + " | ".join(str(c) for c in counts) + " |")

    def width_bin(row: dict) -> str:
        lo, hi = row["width_px"]
        return f">= {lo:.0f} px" if hi is None else f"{lo:.0f}-{hi:.0f} px"

    lines += [
        "",
        f"Labels found by their width in the check's frame (the training fruit is {fruit_px:.0f} px wide): found / "
        f"labelled at confidence {cfg.conf}, and in brackets at the threshold of the best recall at P >= "
        f"{cfg.min_precision}.",
        "",
        "| model | " + " | ".join(width_bin(b) for b in results[0].by_width) + " |",
        "|---|" + "---|" * len(results[0].by_width),
    ]
    for r in results:
        cells = [f"{b['found']}/{b['labels']} ({b['found_at_best']})" for b in r.by_width]
        lines.append(f"| {Path(r.model).name} | " + " | ".join(cells) + " |")
    (args.out / "photo_check.md").write_text("\n".join(lines) + "\n")
    plot_pr(results, args.out / "photo_check_pr.png")
    print("\n".join(lines))
    return 0
