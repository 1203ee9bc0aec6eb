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

from harvest_core.errors import HarvestError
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


def register_train(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train GDA-YOLO11 / YOLO11n-seg offline (paper hyper-parameters by default)",
        description="Train an amodal segmentation model from scratch with Ultralytics, fully offline. Defaults are "
        "the paper's: SGD, lr0 0.01, momentum 0.937, weight decay 5e-4, batch 8, 100 epochs. Writes "
        "PROJECT/MODEL_ID/{weights/best.pt,weights/last.pt,results.csv,results.png,...}.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--model",
        default="GDA",
        help="Table I row (B, G-v1, ..., GDA), model id (gda-yolo11n, yolo11n) or a model YAML",
    )
    p.add_argument(
        "--data",
        type=Path,
        default=None,
        help="Ultralytics data.yaml (default: data/citrus-amodal-v2/data.yaml; with --resume: the checkpoint's)",
    )
    p.add_argument("--model-id", default=None, help="run name and exported model id (default: from --model)")
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--imgsz", type=int, default=640, help="square training size, a multiple of 32")
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr0", type=float, default=0.01)
    p.add_argument("--momentum", type=float, default=0.937)
    p.add_argument("--weight-decay", type=float, default=5e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=0, help="dataloader workers")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: Ultralytics' choice)")
    p.add_argument("--close-mosaic", type=int, default=10, help="last epochs without mosaic augmentation")
    p.add_argument("--patience", type=int, default=100, help="early-stopping patience in epochs")
    p.add_argument("--save-period", type=int, default=-1, help="also keep a checkpoint every N epochs")
    p.add_argument("--fraction", type=float, default=1.0, help="fraction of the training set to use")
    p.add_argument("--cache", action="store_true", help="cache decoded training images in RAM")
    p.add_argument("--project", type=Path, default=Path("runs/train"))
    p.add_argument("--exist-ok", action="store_true", help="reuse PROJECT/MODEL_ID instead of a numbered new dir")
    p.add_argument(
        "--resume",
        type=Path,
        default=None,
        metavar="RUN",
        help="resume an interrupted run (its directory, weights/last.pt or a committed portable.pt); "
        "--data, --workers, --threads and --save-dir apply, other options come from the checkpoint",
    )
    p.add_argument(
        "--weights",
        type=Path,
        default=None,
        help="start from this checkpoint's weights instead of from scratch (fine-tuning on your own photos: "
        "a committed models/*.pt); the schedule starts anew",
    )
    p.add_argument(
        "--save-dir",
        type=Path,
        default=None,
        help="with --resume: the run directory to continue in (default: the checkpoint's own)",
    )
    p.set_defaults(func=needs_train_extra(_train))


def _train(args: argparse.Namespace) -> int:
    _setup_logging()
    from harvest_perception.train.config import TrainConfig
    from harvest_perception.train.trainer import resume_training, run_training

    if args.resume is not None:
        run = resume_training(
            args.resume, workers=args.workers, threads=args.threads, data=args.data, save_dir=args.save_dir
        )
    else:
        model_id = args.model_id or {"GDA": "gda-yolo11n", "B": "yolo11n"}.get(args.model, Path(args.model).stem)
        cfg = TrainConfig(
            model=_resolve_model(args.model),
            data=args.data or Path("data/citrus-amodal-v2/data.yaml"),
            model_id=model_id,
            epochs=args.epochs,
            imgsz=args.imgsz,
            batch=args.batch,
            lr0=args.lr0,
            momentum=args.momentum,
            weight_decay=args.weight_decay,
            seed=args.seed,
            workers=args.workers,
            threads=args.threads,
            close_mosaic=args.close_mosaic,
            patience=args.patience,
            save_period=args.save_period,
            fraction=args.fraction,
            cache=args.cache,
            project=args.project,
            exist_ok=args.exist_ok,
            weights=args.weights,
        )
        run = run_training(cfg)
    LOG.info("run directory: %s", run)
    return 0


# --- export ------------------------------------------------------------------------------------------------------


def register_export(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="export a trained checkpoint to ONNX with the perception service's metadata",
        description="Export weights/best.pt to ONNX (fixed 1x3xHxW input, Ultralytics output layout) and add "
        "metadata: names, imgsz, nm, model_id, data_hash, params, gflops.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("weights", type=Path, help="checkpoint, e.g. runs/train/gda-yolo11n/weights/best.pt")
    p.add_argument("--output", type=Path, required=True, help="destination .onnx")
    p.add_argument("--model-id", required=True, help="model id written into the metadata")
    p.add_argument("--imgsz", type=int, default=None, help="input size (default: the training size)")
    p.add_argument("--opset", type=int, default=17)
    p.add_argument("--no-simplify", action="store_true", help="skip onnxslim")
    p.add_argument("--data", type=Path, default=None, help="data.yaml to hash (default: the training run's)")
    p.set_defaults(func=needs_train_extra(_export))


def _export(args: argparse.Namespace) -> int:
    _setup_logging()
    from harvest_perception.train.config import ExportConfig
    from harvest_perception.train.export import export_onnx

    out = export_onnx(
        ExportConfig(
            weights=args.weights,
            output=args.output,
            model_id=args.model_id,
            imgsz=args.imgsz,
            opset=args.opset,
            simplify=not args.no_simplify,
            data=args.data,
        )
    )
    LOG.info("wrote %s", out)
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
            raise FileNotFoundError(f"--subsets-root {root}: no */data.yaml found")
        subsets.update({p.name: p / "data.yaml" for p in found})
    subsets.update(dict(named))
    return subsets


def register_eval(subparsers) -> None:
    p = subparsers.add_parser(
        "eval",
        help="P, R, mAP@50, mAP@50:95 of amodal masks and boxes, speed, params, GFLOPs",
        description="Evaluate models (.pt or .onnx) on a test set and each occlusion subset; print the paper's "
        "table layout and write OUTPUT/results.{json,md} plus PR-curve plots per run.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--model",
        type=_named_path,
        action="append",
        required=True,
        metavar="NAME=PATH",
        help="model to evaluate (repeat for several)",
    )
    p.add_argument("--data", type=Path, required=True, help="data.yaml of the test set")
    p.add_argument("--split", default="test", help="split of --data (subsets: this split if defined, else test/val)")
    p.add_argument("--subsets-root", type=Path, default=None, help="directory of occlusion subsets, each */data.yaml")
    p.add_argument("--subset", type=_named_path, action="append", default=[], metavar="NAME=DATA_YAML")
    p.add_argument("--imgsz", type=int, default=None, help="default: the size each model was trained/exported at")
    p.add_argument("--batch", type=int, default=8, help="batch for .pt models (.onnx runs at batch 1)")
    p.add_argument("--output", type=Path, default=Path("runs/eval"))
    p.set_defaults(func=needs_train_extra(_eval))


def _eval(args: argparse.Namespace) -> int:
    _setup_logging()
    from harvest_perception.train.config import EvalConfig
    from harvest_perception.train.evaluate import evaluate_all
    from harvest_perception.train.report import markdown_tables, write_report

    cfg = EvalConfig(
        models=dict(args.model),
        data=args.data,
        subsets=_subsets(args.subsets_root, args.subset),
        split=args.split,
        imgsz=args.imgsz,
        batch=args.batch,
        output=args.output,
    )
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
    p.add_argument("--run", type=Path, required=True, help="training run directory")
    p.add_argument("--eval-json", type=Path, required=True, help="results.json written by `harvest eval`")
    p.add_argument("--eval-name", required=True, help="NAME the model had in `harvest eval --model NAME=PATH`")
    p.add_argument("--model-id", default=None, help="default: the ONNX file stem")
    p.add_argument("--notes", default="", help="free text appended under Notes")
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
    )
    out = args.output or args.onnx.with_suffix(".md")
    out.write_text(render_model_card(inp))
    LOG.info("wrote %s", out)
    return 0
