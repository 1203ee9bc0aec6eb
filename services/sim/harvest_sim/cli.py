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

DEFAULT_OUT = "data/citrus-amodal-v2"
DATASET_FLAG_ALIASES = {
    "out": "out_dir",
    "train": "n_train",
    "val": "n_val",
    "test": "n_test",
    "subset-crops": "subset_crops_per_class",
    "subset-canvas": "subset_canvas_px",
    "format": "image_format",
    "domain": "randomisation.domain.factors",
}


DATASET_HELP = "render the synthetic amodal citrus dataset (YOLO-seg + COCO, occlusion subsets)"


def register_dataset(subparsers) -> None:
    # The flags come from DatasetConfig, whose modules import OpenCV and MuJoCo: built only when it runs
    from harvest_core.cli import deferred_command

    deferred_command(subparsers, "dataset", DATASET_HELP, dataset_parser, _run_dataset)


def dataset_parser() -> argparse.ArgumentParser:
    from harvest_core.config import add_config_arguments
    from harvest_sim.dataset import DatasetConfig

    p = argparse.ArgumentParser(
        prog="harvest dataset",
        description="Render the synthetic amodal citrus dataset with MuJoCo: images/{train,val,test} with "
        "AMODAL polygons in the Ultralytics YOLO-seg format, annotations_<split>.json (COCO, amodal "
        "+ visible RLE masks, occlusion ratio), the occlusion-sensitive subsets under occlusion/"
        "{zero,low,medium,high}/, a contact sheet and a READY file. Resumable: rerun the same "
        "command to continue an interrupted run.",
    )
    p.add_argument("-c", "--config", metavar="FILE.toml", help="a TOML file: its [dataset] table or top level")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a config field")
    p.add_argument("--no-progress", action="store_true", help="disable the progress bar")
    # Every DatasetConfig field (nested: labels.*, randomisation.*, randomisation.domain.*, augmentation.*) is a
    # flag; the short names below are the ones the docs use.
    add_config_arguments(
        p,
        DatasetConfig,
        DATASET_FLAG_ALIASES,
        title="DatasetConfig fields",
        description="defaults < --config FILE.toml < HARVEST_DATASET__<FIELD> < --set FIELD=VALUE < these flags",
    )
    return p


def _run_dataset(args: argparse.Namespace) -> int:
    from harvest_core.config import load_config, overrides_from_flags
    from harvest_core.errors import ConfigError
    from harvest_sim.dataset import DatasetConfig, DatasetGenerator

    try:
        cfg = load_config(
            DatasetConfig,
            "dataset",
            args.config,
            [*args.set, *overrides_from_flags(args)],
            base={"out_dir": DEFAULT_OUT},
        )
    except ConfigError as exc:
        log.error("invalid dataset configuration: %s", exc)
        return 2
    log.info("dataset config: %s", cfg)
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
    from harvest_core.cli import parse_args

    args = parse_args(parser, argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
