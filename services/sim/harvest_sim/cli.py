"""``harvest dataset`` and ``harvest contact-sheet`` subcommands (registered through entry points).

Also runnable without the core CLI: ``python -m harvest_sim.cli dataset --help``.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

log = logging.getLogger(__name__)


def register_dataset(subparsers) -> None:
    p = subparsers.add_parser(
        "dataset",
        help="render the synthetic amodal citrus dataset (YOLO-seg + COCO, occlusion subsets)",
        description="Render the synthetic amodal citrus dataset with MuJoCo: images/{train,val,test} with "
        "AMODAL polygons in the Ultralytics YOLO-seg format, annotations_<split>.json (COCO, amodal "
        "+ visible RLE masks, occlusion ratio), the occlusion-sensitive subsets under occlusion/"
        "{zero,low,medium,high}/, a contact sheet and a READY file. Resumable: rerun the same "
        "command to continue an interrupted run.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--out", type=Path, default=Path("data/citrus-amodal-v2"), help="output folder")
    p.add_argument("--seed", type=int, default=0, help="master seed (same seed, same bytes)")
    p.add_argument("--train", type=int, default=700, help="train images (paper: 700)")
    p.add_argument("--val", type=int, default=200, help="val images (paper: 200)")
    p.add_argument("--test", type=int, default=100, help="test images (paper: 100)")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--hfov-deg", type=float, default=65.0, help="horizontal field of view (D415-like)")
    p.add_argument("--views-per-tree", type=int, default=10, help="views rendered per random tree")
    p.add_argument(
        "--subset-crops",
        type=int,
        default=20,
        help="base 256x256 crops per occlusion class (each tripled by augmentation)",
    )
    p.add_argument("--crop-size", type=int, default=256)
    p.add_argument(
        "--subset-canvas",
        type=int,
        default=0,
        help="grey square canvas the subset crops are pasted on, unscaled (0: the frame's long side, so their "
        "fruits keep the training scale at the model input; --crop-size value: no canvas)",
    )
    p.add_argument(
        "--domain",
        default="all",
        help="domain-randomisation factors: 'all', 'none', a list ('sun,jpeg') or 'all,-flare'; known: "
        "sun, backlight, fruit_colour, leaf_colour, specular, flare, blur, exposure, white_balance, "
        "colour_grading, noise, jpeg (see docs/domain-randomisation.md)",
    )
    p.add_argument("--format", choices=["jpg", "png"], default="jpg", help="image file format")
    p.add_argument("--no-progress", action="store_true", help="disable the progress bar")
    p.set_defaults(func=_run_dataset)


def _run_dataset(args: argparse.Namespace) -> int:
    from harvest_sim.dataset import DatasetConfig, DatasetGenerator
    from harvest_sim.domain import DomainRandomisation
    from harvest_sim.validation import ConfigError
    from harvest_sim.views import ViewRandomisation

    try:
        cfg = DatasetConfig(
            out_dir=args.out,
            seed=args.seed,
            n_train=args.train,
            n_val=args.val,
            n_test=args.test,
            width=args.width,
            height=args.height,
            hfov_deg=args.hfov_deg,
            views_per_tree=args.views_per_tree,
            subset_crops_per_class=args.subset_crops,
            crop_size=args.crop_size,
            subset_canvas_px=args.subset_canvas,
            image_format=args.format,
            randomisation=ViewRandomisation(domain=DomainRandomisation(factors=args.domain)),
        )
    except ConfigError as exc:
        log.error("invalid dataset configuration: %s", exc)
        return 2
    from harvest_sim.dataset import DatasetVersionError

    try:
        info = DatasetGenerator(cfg, progress=not args.no_progress).run()
    except DatasetVersionError as exc:
        log.error("%s", exc)
        return 2
    print(
        json.dumps(
            {"out": str(cfg.out_dir), "counts": info["counts"], "subsets": info["subsets"], "sha256": info["sha256"]},
            indent=2,
        )
    )
    return 0


def register_contact_sheet(subparsers) -> None:
    p = subparsers.add_parser(
        "contact-sheet",
        help="draw dataset images with amodal (yellow) and visible (cyan) outlines into one PNG",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--root", type=Path, default=Path("data/citrus-amodal-v2"), help="dataset folder")
    p.add_argument("--split", default="val", help="train, val or test")
    p.add_argument(
        "--annotations",
        type=Path,
        default=None,
        help="a COCO file to draw instead (e.g. occlusion/high/annotations.json)",
    )
    p.add_argument("--images", type=int, default=12)
    p.add_argument("--out", type=Path, default=None, help="PNG path (default: <root>/contact_sheet_<split>.png)")
    p.add_argument(
        "--domain-factors",
        action="store_true",
        help="render the domain-randomisation sheet instead: a few views, each with no factor, every single "
        "factor alone, and all factors (no dataset needed)",
    )
    p.add_argument("--seed", type=int, default=3, help="with --domain-factors: the scene seed")
    p.set_defaults(func=_run_contact_sheet)


def _run_contact_sheet(args: argparse.Namespace) -> int:
    from harvest_sim.contact_sheet import contact_sheet, domain_contact_sheet

    if args.domain_factors:
        out = args.out or Path("docs/domain-randomisation.png")
        domain_contact_sheet(out, seed=args.seed)
        print(out)
        return 0

    out = args.out or args.root / f"contact_sheet_{args.split}.png"
    contact_sheet(args.root, args.split, out, n_images=args.images, annotations_file=args.annotations)
    print(out)
    return 0


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    parser = argparse.ArgumentParser(prog="harvest-sim")
    sub = parser.add_subparsers(dest="command", required=True)
    register_dataset(sub)
    register_contact_sheet(sub)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
