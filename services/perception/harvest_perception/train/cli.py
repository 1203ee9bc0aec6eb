"""``harvest train | export | eval | arch`` subcommands (entry points of the ``harvest.commands`` group).

Each ``register_*`` adds a parser and sets ``func`` to a handler returning an exit code. Heavy imports (torch,
Ultralytics) happen inside the handlers so ``harvest --help`` stays fast.
"""

from __future__ import annotations

import argparse
import functools
import logging
import shlex
import sys
from pathlib import Path

from harvest_core.errors import ConfigError, HarvestError
from harvest_core.occlusion import LEVEL_NAMES

__all__ = ["register_arch", "register_eval", "register_export", "register_model_card", "register_train"]

LOG = logging.getLogger(__name__)


# Top-level modules of the [train] extra (pyproject.toml); the runtime service needs none of them.
TRAIN_EXTRA_MODULES = frozenset({"torch", "torchvision", "ultralytics", "onnx", "onnxslim", "yaml", "matplotlib"})


class TrainExtraMissing(HarvestError):
    """A training command was run where the [train] extra is not installed; the message says what to install."""


def needs_train_extra(handler):
    """Turn a missing [train] package into one line naming the extra to install, instead of a traceback."""

    @functools.wraps(handler)
    def run(args: argparse.Namespace) -> int:
        try:
            return handler(args)
        except ModuleNotFoundError as exc:
            top = (exc.name or "").split(".")[0]
            if top not in TRAIN_EXTRA_MODULES:
                raise
            raise TrainExtraMissing(
                f"harvest {args.command} needs the [train] extra ({top} is not installed): "
                "pip install -c requirements/constraints.txt './services/perception[train]'"
            ) from None

    return run


def _setup_logging() -> None:
    if not logging.getLogger().handlers:
        logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _named_path(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, Path(path)


def _resolve_model(name: str) -> str:
    from harvest_perception.train.architectures import architecture

    try:
        return architecture(name).config
    except KeyError:
        return name  # a YAML path or file name, checked when loaded


# --- train -------------------------------------------------------------------------------------------------------


_LAYERS = "defaults < --config FILE.toml < HARVEST_{0}__<FIELD> < --set FIELD=VALUE < these flags"


def _config_flags(p: argparse.ArgumentParser, cls: type, service: str, exclude: set[str]) -> None:
    """--config / --set and one flag per typed field (harvest_core.config generates them, as for services)."""
    from harvest_core.config import add_config_arguments

    p.add_argument("-c", "--config", metavar="FILE.toml", help=f"a TOML file: its [{service}] table or top level")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override a config field")
    add_config_arguments(
        p, cls, exclude=exclude, title=f"{cls.__name__} fields", description=_LAYERS.format(service.upper())
    )


def _load(cls: type, service: str, args: argparse.Namespace, base: dict | None = None, extra: tuple = ()):
    from harvest_core.config import load_config, overrides_from_flags

    return load_config(cls, service, args.config, [*args.set, *overrides_from_flags(args), *extra], base=base)


def _given(args: argparse.Namespace, field_name: str) -> bool:
    """Whether a field was set by a flag or --set (not by a default)."""
    from harvest_core.config import FLAG_DEST

    flagged = getattr(args, FLAG_DEST + field_name, None) is not None
    return flagged or any(s.split("=", 1)[0].strip() == field_name for s in args.set)


def register_train(subparsers) -> None:
    from harvest_perception.train.config import TrainConfig

    p = subparsers.add_parser(
        "train",
        help="train GDA-YOLO11 / YOLO11n-seg offline (paper hyper-parameters by default)",
        description="Train an amodal segmentation model from scratch with Ultralytics, fully offline. Defaults are "
        "the paper's: SGD, lr0 0.01, momentum 0.937, weight decay 5e-4, batch 8, 100 epochs. Writes "
        "PROJECT/MODEL_ID/{weights/best.pt,weights/last.pt,results.csv,results.png,...}.",
    )
    p.add_argument(
        "--model",
        default=None,
        help="Table I row (B, G-v1, ..., GDA), model id (gda-yolo11n, yolo11n) or a model YAML (default: GDA)",
    )
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="RUN",
        help="resume an interrupted run (its directory, weights/last.pt or a committed portable.pt); "
        "--data, --workers, --threads and --save-dir apply, other options come from the checkpoint",
    )
    p.add_argument(
        "--save-dir",
        type=Path,
        default=None,
        help="with --resume: the run directory to continue in (default: the checkpoint's own)",
    )
    _config_flags(p, TrainConfig, "train", exclude={"model"})
    p.set_defaults(func=needs_train_extra(_train))


def _train(args: argparse.Namespace) -> int:
    _setup_logging()
    from harvest_perception.train.config import TrainConfig
    from harvest_perception.train.trainer import resume_training, run_training

    extra: list[str] = []
    if args.model is not None:
        extra.append(f"model={_resolve_model(args.model)}")
        if not _given(args, "model_id"):
            extra.append(f"model_id={ {'GDA': 'gda-yolo11n', 'B': 'yolo11n'}.get(args.model, Path(args.model).stem) }")
    cfg = _load(TrainConfig, "train", args, extra=tuple(extra))
    if args.resume is not None:
        data = cfg.data if _given(args, "data") else None
        run = resume_training(args.resume, workers=cfg.workers, threads=cfg.threads, data=data, save_dir=args.save_dir)
    else:
        LOG.info("training config: %s", cfg)
        run = run_training(cfg)
    LOG.info("run directory: %s", run)
    return 0


# --- export ------------------------------------------------------------------------------------------------------


def register_export(subparsers) -> None:
    from harvest_perception.train.config import ExportConfig

    p = subparsers.add_parser(
        "export",
        help="export a trained checkpoint to ONNX with the perception service's metadata (--int8: and its INT8 model)",
        description="Export weights/best.pt to ONNX (fixed 1x3xHxW input, Ultralytics output layout) and add "
        "metadata: names, imgsz, nm, model_id, data_hash, params, gflops. With --int8 also write NAME.int8.onnx "
        "beside it: static INT8 quantisation (onnxruntime QDQ, per-channel weights) calibrated on dataset images, "
        "the same metadata plus precision=int8. Given an exported .onnx with --int8, only quantise it.",
    )
    p.add_argument(
        "weights",
        type=Path,
        help="checkpoint, e.g. runs/train/gda-yolo11n/weights/best.pt, or an exported .onnx (with --int8)",
    )
    p.add_argument("--no-simplify", action="store_true", help="skip onnxslim (the same as --simplify false)")
    _config_flags(p, ExportConfig, "export", exclude={"weights"})
    p.set_defaults(func=needs_train_extra(_export))


def _export(args: argparse.Namespace) -> int:
    _setup_logging()
    from harvest_perception.train.config import ExportConfig
    from harvest_perception.train.export import export_models

    extra = ("simplify=false",) if args.no_simplify else ()
    from harvest_core.digest import file_sha256

    for out in export_models(_load(ExportConfig, "export", args, base={"weights": str(args.weights)}, extra=extra)):
        LOG.info("wrote %s (model sha256:%s)", out, file_sha256(out))  # the model's hash, not its dataset's
    return 0


# --- eval --------------------------------------------------------------------------------------------------------


def _subsets(root: Path | None, named: list[tuple[str, Path]]) -> dict[str, Path]:
    subsets: dict[str, Path] = {}
    if root is not None:
        order = list(LEVEL_NAMES)
        found = sorted(
            (p.parent for p in root.glob("*/data.yaml")),
            key=lambda p: (order.index(p.name) if p.name in order else len(order), p.name),
        )
        if not found:
            raise ConfigError("subsets_root", f"{root}: no */data.yaml found")
        subsets.update({p.name: p / "data.yaml" for p in found})
    subsets.update(dict(named))
    return subsets


def register_eval(subparsers) -> None:
    from harvest_perception.train.config import EvalConfig

    p = subparsers.add_parser(
        "eval",
        help="P, R, mAP@50, mAP@50:95 of amodal masks and boxes, speed, params, GFLOPs",
        description="Evaluate models (.pt or .onnx) on a test set and each occlusion subset; print the paper's "
        "table layout and write OUTPUT/results.{json,md} plus PR-curve plots per run.",
    )
    p.add_argument(
        "--model",
        type=_named_path,
        action="append",
        required=True,
        metavar="NAME=PATH",
        help="model to evaluate (repeat for several)",
    )
    p.add_argument("--subsets-root", type=Path, default=None, help="directory of occlusion subsets, each */data.yaml")
    p.add_argument("--subset", type=_named_path, action="append", default=[], metavar="NAME=DATA_YAML")
    _config_flags(p, EvalConfig, "eval", exclude={"models", "subsets"})
    p.set_defaults(func=needs_train_extra(_eval))


def _eval(args: argparse.Namespace) -> int:
    _setup_logging()
    from harvest_perception.train.config import EvalConfig
    from harvest_perception.train.evaluate import evaluate_all
    from harvest_perception.train.report import markdown_tables, write_report

    base = {"models": dict(args.model), "subsets": _subsets(args.subsets_root, args.subset)}
    cfg = _load(EvalConfig, "eval", args, base=base)
    results = evaluate_all(cfg)
    command = shlex.join(["harvest", *sys.argv[1:]]) if "eval" in sys.argv[1:2] else shlex.join(sys.argv)
    json_path, md_path = write_report(results, cfg.output, command)
    print(markdown_tables(results))
    LOG.info("wrote %s and %s", json_path, md_path)
    return 0


# --- arch --------------------------------------------------------------------------------------------------------


def register_arch(subparsers) -> None:
    p = subparsers.add_parser(
        "arch",
        help="params and GFLOPs of every Table I model beside the paper's",
        description="Build every Table I YAML and print fused params / GFLOPs at 640 beside the paper's figures.",
    )
    p.add_argument("--markdown", type=Path, default=None, help="also write the table to this file")
    p.set_defaults(func=needs_train_extra(_arch))


def _arch(args: argparse.Namespace) -> int:
    _setup_logging()
    from harvest_perception.train.architectures import TABLE_I
    from harvest_perception.train.complexity import COUNTING, model_complexity
    from harvest_perception.train.model import GDASegmentationModel

    lines = ["| M | YAML | params (M) | paper (M) | GFLOPs@640 | paper GFLOPs |", "|---|---|---|---|---|---|"]
    for row, arch in TABLE_I.items():
        c = model_complexity(GDASegmentationModel(arch.config, verbose=False))
        lines.append(
            f"| {row} | {arch.config} | {c.params_m:.3f} | {arch.paper_params_m:.2f} | {c.gflops_640:.2f} "
            f"| {arch.paper_gflops:.1f} |"
        )
    table = "\n".join(lines) + f"\n\nOurs: {COUNTING}. Paper: Ultralytics 8.3 fused summary.\n"
    print(table)
    if args.markdown:
        args.markdown.write_text(table)
    return 0


# --- model-card --------------------------------------------------------------------------------------------------


def register_model_card(subparsers) -> None:
    p = subparsers.add_parser(
        "model-card",
        help="write the model card of an exported ONNX from its run and `harvest eval` results",
        description="Render NAME.md beside a committed ONNX: data and hash, seed, epochs, image size, metrics on "
        "every evaluated set, params, GFLOPs and the exact commands.",
    )
    p.add_argument("--onnx", type=Path, required=True)
    p.add_argument("--run", type=Path, default=None, help="training run directory (not for an INT8 model)")
    p.add_argument("--eval-json", type=Path, required=True, help="results.json written by `harvest eval`")
    p.add_argument("--eval-name", required=True, help="NAME the model had in `harvest eval --model NAME=PATH`")
    p.add_argument(
        "--baseline-name", default="", help="INT8 card: NAME of its float model in the same eval, for the deltas"
    )
    p.add_argument("--model-id", default=None, help="default: the ONNX file stem")
    p.add_argument("--notes", default="", help="free text appended under Notes")
    p.add_argument(
        "--train-fruit-px",
        type=float,
        default=None,
        help="median training fruit width in a 640x480 frame (`harvest photo-check` reads it from the card)",
    )
    p.add_argument("--output", type=Path, default=None, help="default: the ONNX path with .md")
    p.set_defaults(func=needs_train_extra(_model_card))


def _model_card(args: argparse.Namespace) -> int:
    _setup_logging()
    from harvest_perception.train.model_card import ModelCardInputs, render_model_card

    inp = ModelCardInputs(
        model_id=args.model_id or args.onnx.stem,
        onnx=args.onnx,
        run_dir=args.run,
        eval_json=args.eval_json,
        eval_name=args.eval_name,
        notes=args.notes,
        baseline_name=args.baseline_name,
        train_fruit_px=args.train_fruit_px,
    )
    out = args.output or args.onnx.with_suffix(".md")  # yolo11n.int8.onnx -> yolo11n.int8.md
    out.write_text(render_model_card(inp))
    LOG.info("wrote %s", out)
    return 0
