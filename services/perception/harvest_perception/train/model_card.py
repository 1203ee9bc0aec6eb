"""Model cards for committed ONNX files, written from the run record, the ONNX metadata and `harvest eval`."""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

from harvest_perception.train.complexity import COUNTING
from harvest_perception.train.trainer import RUN_INFO

__all__ = ["ModelCardInputs", "render_model_card", "training_seconds"]


@dataclass(frozen=True)
class ModelCardInputs:
    model_id: str
    onnx: Path
    run_dir: Path | None  # the training run; None for an INT8 model (its float model's card has the training)
    eval_json: Path
    eval_name: str  # the NAME the model had in `harvest eval --model NAME=PATH`
    notes: str = ""
    baseline_name: str = ""  # INT8 card: the NAME of the float model in the same `harvest eval` run
    # the median training fruit width in a 640x480 frame: `harvest photo-check` reads it from the card
    train_fruit_px: float | None = None

    def __post_init__(self) -> None:
        for field_name in ("onnx", "eval_json"):
            if not Path(getattr(self, field_name)).is_file():
                raise FileNotFoundError(f"ModelCardInputs.{field_name}: {getattr(self, field_name)} does not exist")
        if self.run_dir is not None and not (Path(self.run_dir) / RUN_INFO).is_file():
            raise FileNotFoundError(f"ModelCardInputs.run_dir: {self.run_dir} has no {RUN_INFO}")


def _training_summary(run_dir: Path) -> tuple[int, float, dict[str, str]]:
    """Epochs completed, wall-clock training seconds, and the last row of results.csv."""
    with open(run_dir / "results.csv", newline="") as f:
        rows = [{k.strip(): v.strip() for k, v in row.items()} for row in csv.DictReader(f)]
    if not rows:
        return 0, 0.0, {}
    return int(float(rows[-1]["epoch"])), training_seconds([float(r.get("time") or 0.0) for r in rows]), rows[-1]


def training_seconds(times_s: list[float]) -> float:
    """Total training time from results.csv's cumulative ``time`` column. A resumed run restarts that clock
    (a resume from a local last.pt starts again from zero), so each drop starts a new segment that is added."""
    total, segment_end = 0.0, 0.0
    for t in times_s:
        if t < segment_end:
            total += segment_end
        segment_end = t
    return total + segment_end


def _results(evaluation: dict, path: Path, name: str) -> list[dict]:
    results = [r for r in evaluation["results"] if r["model"] == name]
    if not results:
        raise ValueError(f"{path} has no results for model {name!r}")
    return results


def _render_int8_card(inp: ModelCardInputs, meta: dict[str, str], evaluation: dict, results: list[dict]) -> str:
    """The card of a ``harvest export --int8`` model: how it was quantised and its own metrics, beside its float
    model's from the same evaluation run when ``baseline_name`` names it. Training facts are the float card's."""
    quant = json.loads(meta.get("quantization", "{}"))
    float_name = quant.get("float_model", "?")
    base = (
        {(r["dataset"], r["split"]): r for r in _results(evaluation, inp.eval_json, inp.baseline_name)}
        if (inp.baseline_name)
        else {}
    )
    lines = [
        f"# Model card: {inp.model_id}",
        "",
        (
            f"- File: `{inp.onnx.name}`, the INT8 model of `{float_name}` (training, data and architecture: "
            f"`{float_name.removesuffix('.onnx')}.md`); same input, outputs and metadata (model_id "
            f"`{meta.get('model_id', '?')}`, nm = {meta.get('nm', '?')}), plus `precision` = int8 and `quantization`"
        ),
        f"- Quantisation: {quant.get('method', '?')}; quantised ops {', '.join(quant.get('ops', []))}; the head's "
        "box/score decoding left float",
        f"- Calibration: {quant.get('calibration_images', '?')} images from `{quant.get('calibration_data', '?')}` "
        "(training split, spread evenly), letterboxed as the perception service does",
        f"- Size on disk: {inp.onnx.stat().st_size / 1e6:.1f} MB",
        f"- Training data hash (of the float model): `{meta.get('data_hash', '?')}`",
        *_fruit_line(inp),
        "- Runs on onnxruntime (`--model NAME.int8.onnx`) and OpenVINO (`--set backend=openvino --set "
        "openvino_precision=int8`)",
        "",
        "## Metrics (amodal masks; boxes in brackets)" + (f"; Δ = INT8 - f32 `{inp.baseline_name}`" if base else ""),
        "",
    ]
    if base:
        lines += [
            "| data | split | images | P | R | mAP@50 | Δ mAP@50 | mAP@50:95 | Δ mAP@50:95 | box mAP@50:95 | T (ms) |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
    else:
        lines += [
            "| data | split | images | P | R | mAP@50 | mAP@50:95 | box mAP@50:95 | T (ms) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
    for r in results:
        m, b = r["mask"], r["box"]
        f = base.get((r["dataset"], r["split"]))
        delta = (
            [f"{m['map50'] - f['mask']['map50']:+.3f}", f"{m['map50_95'] - f['mask']['map50_95']:+.3f}"] if f else []
        )
        cells = [r["dataset"], r["split"], str(r["images"]), f"{m['precision']:.3f}", f"{m['recall']:.3f}"]
        cells += (
            [f"{m['map50']:.3f}", *delta[:1], f"{m['map50_95']:.3f}", *delta[1:]]
            if base
            else [
                f"{m['map50']:.3f}",
                f"{m['map50_95']:.3f}",
            ]
        )
        cells += [f"({b['map50_95']:.3f})", f"{r['inference_ms']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += [
        "",
        "T: onnxruntime CPU inference per image inside Ultralytics' validator (batch 1), on a shared 2-core machine;",
        "speed per backend and precision: docs/backends.md.",
        "",
        "## Commands",
        "",
        "```",
        f"harvest export {inp.onnx.parent / float_name} --int8 --calibration-images {quant.get('calibration_images', '?')} "
        f"--calibration-data {quant.get('calibration_data', '?')}",
        evaluation["command"],
        "```",
    ]
    if inp.notes:
        lines += ["", "## Notes", "", inp.notes]
    return "\n".join(lines) + "\n"


def _start(run: dict) -> str:
    """Where the weights began: a card must not call a fine-tuned or continued model "from scratch"."""
    init = run.get("init_weights")
    return f"from the weights of `{init}`" if init else "from scratch"


def _schedule(cfg: dict) -> str:
    """The schedule fields, where they differ from Ultralytics' defaults (lrf 0.01, 3 warm-up epochs)."""
    text = ""
    if cfg.get("lrf", 0.01) != 0.01:
        text += f", lrf {cfg['lrf']}"
    if cfg.get("warmup_epochs", 3.0) != 3.0:
        text += f", {cfg['warmup_epochs']:g} warm-up epochs"
    return text


def _fruit_line(inp: ModelCardInputs) -> list[str]:
    if inp.train_fruit_px is None:
        return []
    return [
        f"- Training fruit width: {inp.train_fruit_px:.1f} px, the median fruit box width in a 640x480 frame of the "
        "training data: the size `harvest photo-check` scales photos to"
    ]


def render_model_card(inp: ModelCardInputs) -> str:
    from harvest_perception.train.export import onnx_input_shape, read_onnx_metadata

    meta = read_onnx_metadata(inp.onnx)
    evaluation = json.loads(inp.eval_json.read_text())
    results = _results(evaluation, inp.eval_json, inp.eval_name)
    if meta.get("precision") == "int8":
        return _render_int8_card(inp, meta, evaluation, results)
    if inp.run_dir is None:
        raise ValueError(f"{inp.onnx} is a float model: its card needs the training run directory")
    run = json.loads((inp.run_dir / RUN_INFO).read_text())
    epochs_done, seconds, _ = _training_summary(inp.run_dir)
    cfg = run["config"]
    h, w = json.loads(meta["imgsz"]) if "imgsz" in meta else (cfg["imgsz"], cfg["imgsz"])
    dims = onnx_input_shape(inp.onnx)
    dynamic = any(isinstance(d, str) for d in dims[2:])
    shape = f"1x3xHxW, dynamic (H, W multiples of 32; default {w}x{h})" if dynamic else f"1x3x{h}x{w}"
    export_flags = (" --dynamic" if dynamic else "") + (f" --imgsz {h}" if h != cfg["imgsz"] else "")
    lines = [
        f"# Model card: {inp.model_id}",
        "",
        (
            f"- File: `{inp.onnx.name}` (ONNX opset {meta.get('opset', '?')}, input {shape}, "
            f"outputs output0 [1, 4+nc+nm, anchors] and output1 [1, nm, H/4, W/4], nm = {meta['nm']})"
        ),
        f"- Architecture: `{Path(run['model_yaml']).name}` (see docs/model.md)",
        f"- Classes: {meta['names']}",
        f"- Training data: `{cfg['data']}`, hash `{run['data_hash']}`",
        *_fruit_line(inp),
        (
            f"- Seed {cfg['seed']}; {epochs_done} of {cfg['epochs']} epochs completed; image size {cfg['imgsz']}; batch "
            f"{cfg['batch']}; {cfg['optimizer']} lr0 {cfg['lr0']}, momentum {cfg['momentum']}, weight decay "
            f"{cfg['weight_decay']}{_schedule(cfg)}; {_start(run)}; CPU ({run.get('torch', '?')}), "
            f"{seconds / 60:.0f} min of training"
        ),
        (
            f"- Size: {int(meta['params']) / 1e6:.3f} M parameters, {float(meta['gflops']):.1f} GFLOPs at 640x640 "
            f"({COUNTING})"
        ),
        "",
        "## Metrics (amodal masks; boxes in brackets)",
        "",
        "| data | split | images | P | R | mAP@50 | mAP@50:95 | box mAP@50:95 | T (ms) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        m, b = r["mask"], r["box"]
        lines.append(
            f"| {r['dataset']} | {r['split']} | {r['images']} | {m['precision']:.3f} | {m['recall']:.3f} | "
            f"{m['map50']:.3f} | {m['map50_95']:.3f} | ({b['map50_95']:.3f}) | {r['inference_ms']:.1f} |"
        )
    lines += [
        "",
        "T: onnxruntime CPU inference per image inside Ultralytics' validator (batch 1), on a shared 2-core machine.",
        "",
        "## Commands",
        "",
        "```",
        run["command"],
        *[c for c in run.get("resumed", [])],
        f"harvest export {inp.run_dir / 'weights' / 'best.pt'} --output {inp.onnx} --model-id {inp.model_id}"
        + export_flags,
        evaluation["command"],
        "```",
    ]
    if inp.notes:
        lines += ["", "## Notes", "", inp.notes]
    return "\n".join(lines) + "\n"
