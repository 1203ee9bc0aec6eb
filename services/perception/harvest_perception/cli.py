"""``harvest segment IMAGE|DIR --model PATH``: offline segmentation to overlay PNGs and COCO JSON."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from .config import DEFAULT_MODEL

__all__ = ["register_segment", "segment_command"]

log = logging.getLogger(__name__)

DESCRIPTION = """\
Segment images offline with the same pipeline as the service and write, into --out:
  <image stem>.png   the image with each instance's amodal mask, contour, box and score drawn on it
  masks.json         COCO results: images, categories (from the model's class names) and one annotation per
                     instance (uncompressed RLE segmentation, bbox [x, y, w, h], score, area)
IMAGE|DIR is an image file or a folder (searched for .jpg/.jpeg/.png/.bmp, add --recursive for subfolders).
"""


def register_segment(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "segment",
        help="segment images offline: overlay PNGs and COCO JSON masks",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("source", metavar="IMAGE|DIR", type=Path, help="an image or a folder of images")
    p.add_argument(
        "--model", metavar="PATH", default="", help=f"YOLO-seg ONNX file (default: the packaged {DEFAULT_MODEL})"
    )
    p.add_argument("-o", "--out", type=Path, default=Path("runs/segment"), help="output folder (default runs/segment)")
    p.add_argument("--conf", type=float, default=0.25, help="score threshold (default 0.25)")
    p.add_argument("--iou", type=float, default=0.7, help="NMS IoU threshold (default 0.7)")
    p.add_argument("--max-det", type=int, default=300, help="most instances per image (default 300)")
    p.add_argument(
        "--provider", action="append", metavar="NAME", help="onnxruntime provider: cpu, cuda, tensorrt, openvino"
    )
    p.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads (default 2; 0 = all cores)")
    p.add_argument("--recursive", action="store_true", help="search DIR recursively")
    p.add_argument("--no-overlay", action="store_true", help="write masks.json only")
    p.set_defaults(func=segment_command)


def segment_command(args: argparse.Namespace) -> int:
    from harvest_core.config import load_config
    from harvest_core.errors import ConfigError

    from .config import PerceptionConfig
    from .offline import find_images, segment_images
    from .service import build_segmenter

    overrides = [f"conf={args.conf}", f"iou={args.iou}", f"max_det={args.max_det}", f"intra_op_threads={args.threads}"]
    if args.model:
        overrides.append(f"model={args.model}")
    if args.provider:
        overrides.append("providers=" + ",".join(args.provider))
    try:
        cfg = load_config(PerceptionConfig, "perception", None, overrides, environ={})
    except ConfigError as exc:
        log.error("%s", exc)
        return 2
    images = find_images(args.source, args.recursive)
    if not images:
        log.error("no images found at %s", args.source)
        return 2
    segmenter = build_segmenter(cfg)
    summary = segment_images(segmenter, images, args.out, overlays=not args.no_overlay)
    print(
        f"{summary.images} images, {summary.instances} instances, "
        f"{summary.mean_ms:.1f} ms/image -> {summary.coco_path}"
        + ("" if args.no_overlay else f" and overlays in {args.out}")
    )
    return 0 if summary.failed == 0 else 1
