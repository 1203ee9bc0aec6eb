"""Tables in the paper's layout (Table I / II columns), as markdown, and the JSON record of an evaluation."""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path

from harvest_perception.train.complexity import COUNTING
from harvest_perception.train.evaluate import EvalResult

__all__ = ["markdown_tables", "write_report"]

_HEADER = "| M | P | R | @50 | @50:95 | T (ms) | G | PN (M) |\n|---|---|---|---|---|---|---|---|"


def _row(r: EvalResult, kind: str) -> str:
    m = r.mask if kind == "mask" else r.box
    g = f"{r.gflops_640:.1f}" if r.gflops_640 is not None else "-"
    pn = f"{r.params / 1e6:.2f}" if r.params is not None else "-"
    return (
        f"| {r.model} | {m.precision:.3f} | {m.recall:.3f} | {m.map50:.3f} | {m.map50_95:.3f} "
        f"| {r.inference_ms:.1f} | {g} | {pn} |"
    )


def markdown_tables(results: Iterable[EvalResult]) -> str:
    """One table per dataset and kind (amodal masks first, then boxes), models as rows."""
    results = list(results)
    datasets = list(dict.fromkeys(r.dataset for r in results))
    parts = []
    for kind, title in (("mask", "Amodal masks"), ("box", "Boxes")):
        for dataset in datasets:
            rows = [r for r in results if r.dataset == dataset]
            first = rows[0]
            parts.append(
                f"#### {title}: {dataset} ({first.split} split, {first.images} images, "
                f"{first.instances} instances)\n\n{_HEADER}\n" + "\n".join(_row(r, kind) for r in rows)
            )
    parts.append(
        f"T: inference time per image (Ultralytics validator, batch as run, CPU). G: GFLOPs at 640x640, "
        f"PN: parameters; counting: {COUNTING}."
    )
    return "\n\n".join(parts) + "\n"


def write_report(results: list[EvalResult], output: Path, command: str) -> tuple[Path, Path]:
    """Write ``results.json``, ``results.md`` and ``mask_pr_curves.png`` under ``output``."""
    from harvest_perception.train.plots import plot_pr_curves

    output.mkdir(parents=True, exist_ok=True)
    json_path, md_path = output / "results.json", output / "results.md"
    json_path.write_text(
        json.dumps({"command": command, "counting": COUNTING, "results": [r.to_dict() for r in results]}, indent=2)
    )
    plot = plot_pr_curves(results, output / "mask_pr_curves.png")
    md_path.write_text(
        f"# Evaluation\n\nCommand: `{command}`\n\n{markdown_tables(results)}\n![PR curves]({plot.name})\n"
    )
    return json_path, md_path
