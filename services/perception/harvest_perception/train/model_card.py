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
    run_dir: Path
    eval_json: Path
    eval_name: str  # the NAME the model had in `harvest eval --model NAME=PATH`
    notes: str = ""

    def __post_init__(self) -> None:
        for field_name in ("onnx", "eval_json"):
            if not Path(getattr(self, field_name)).is_file():
                raise FileNotFoundError(f"ModelCardInputs.{field_name}: {getattr(self, field_name)} does not exist")
        if not (Path(self.run_dir) / RUN_INFO).is_file():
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


def render_model_card(inp: ModelCardInputs) -> str:
    from harvest_perception.train.export import read_onnx_metadata

    meta = read_onnx_metadata(inp.onnx)
    run = json.loads((inp.run_dir / RUN_INFO).read_text())
    evaluation = json.loads(inp.eval_json.read_text())
    results = [r for r in evaluation["results"] if r["model"] == inp.eval_name]
    if not results:
        raise ValueError(f"{inp.eval_json} has no results for model {inp.eval_name!r}")
    epochs_done, seconds, _ = _training_summary(inp.run_dir)
    cfg = run["config"]
    lines = [
        f"# Model card: {inp.model_id}",
        "",
        (
            f"- File: `{inp.onnx.name}` (ONNX opset {meta.get('opset', '?')}, input 1x3x{cfg['imgsz']}x{cfg['imgsz']}, "
            f"outputs output0 [1, 4+nc+nm, anchors] and output1 [1, nm, H/4, W/4], nm = {meta['nm']})"
        ),
        f"- Architecture: `{Path(run['model_yaml']).name}` (see docs/model.md)",
        f"- Classes: {meta['names']}",
        f"- Training data: `{cfg['data']}`, hash `{run['data_hash']}`",
        (
            f"- Seed {cfg['seed']}; {epochs_done} of {cfg['epochs']} epochs completed; image size {cfg['imgsz']}; batch "
            f"{cfg['batch']}; {cfg['optimizer']} lr0 {cfg['lr0']}, momentum {cfg['momentum']}, weight decay "
            f"{cfg['weight_decay']}; from scratch; CPU ({run.get('torch', '?')}), {seconds / 60:.0f} min of training"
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
        f"harvest export {inp.run_dir / 'weights' / 'best.pt'} --output {inp.onnx} --model-id {inp.model_id}",
        evaluation["command"],
        "```",
    ]
    if inp.notes:
        lines += ["", "## Notes", "", inp.notes]
    return "\n".join(lines) + "\n"
