"""The paper's Table III from experiment runs: per model and occlusion level the occlusion-subset mask
mAP@50 and mAP@50:95 (from ``harvest eval``'s results.json), successes out of N, H with its Wilson 95 %
interval, beside the paper's numbers; R-squared between subset mAP@50 and H per model; a paired exact McNemar
test of two models on the shared seeds; the failure classes per level; and the plots.

``harvest table3 --run gda=runs/exp-gda --run yolo11n=runs/exp-b --run oracle=runs/exp-oracle
--eval runs/eval/results.json --eval-name gda=gda-yolo11n --eval-name yolo11n=yolo11n -o lab/experiments/table3``
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from harvest_bringup.records import FAILURE_CLASSES, LEVEL_ORDER, TrialLog, TrialRecord, classify
from harvest_bringup.stats import mcnemar_exact, r_squared, wilson_interval

__all__ = ["PAPER_H", "build_table3", "main", "register_table3"]

log = logging.getLogger(__name__)

# Paper, Table III: harvest success H (%) at zero / low / medium / high occlusion, 54 trials each.
PAPER_H = {
    "gda": (92.59, 85.18, 48.14, 22.22),
    "yolo11n": (96.29, 85.18, 44.44, 18.51),
}
PAPER_R2 = 0.986  # GDA-YOLO11, subset mAP@50 vs H


def _subset_map(eval_json: Path | list[Path] | None, eval_name: str | None) -> dict[str, dict]:
    """Per-subset mask metrics of ``eval_name`` from one or more `harvest eval` results.json files."""
    if eval_json is None or eval_name is None:
        return {}
    paths = [eval_json] if isinstance(eval_json, (str, Path)) else eval_json
    out: dict[str, dict] = {}
    for path in paths:
        doc = json.loads(Path(path).read_text())
        out.update({r["dataset"]: r["mask"] for r in doc["results"] if r["model"] == eval_name})
    return out


def build_table3(
    runs: dict[str, list[TrialRecord]],
    subset_maps: dict[str, dict[str, dict]] | None = None,
    reruns: dict[str, list[TrialRecord]] | None = None,
) -> dict:
    """Everything Table III needs, as plain data (JSON-ready: no NaN). ``reruns``: per model, the records that
    were replaced by running their trial again (``trials.rerun.jsonl``), counted per level."""
    subset_maps = subset_maps or {}
    reruns = reruns or {}
    out: dict = {"models": {}, "paired": {}, "paper": {"H": PAPER_H, "r2_gda": PAPER_R2}}
    by_seed: dict[str, dict[tuple[str, int], bool]] = {}
    for name, records in runs.items():
        rows: list[dict[str, Any]] = []
        maps = subset_maps.get(name, {})
        for lv in LEVEL_ORDER:
            rs = [r for r in records if r.level == lv]
            if not rs:
                continue
            k = sum(r.picked for r in rs)
            lo, hi = wilson_interval(k, len(rs))
            m = maps.get(lv, {})
            rows.append(
                {
                    "level": lv,
                    "n": len(rs),
                    "picked": k,
                    "H": k / len(rs),
                    "H_ci95": [lo, hi],
                    "map50": m.get("map50"),
                    "map50_95": m.get("map50_95"),
                    "failures": {c: sum(r.failure_class == c for r in rs) for c in FAILURE_CLASSES},
                    "rerun": sum(r.level == lv for r in reruns.get(name, [])),
                }
            )
        xs = [r["map50"] for r in rows]
        r2 = r_squared(xs, [r["H"] for r in rows]) if all(x is not None for x in xs) else None
        out["models"][name] = {"rows": rows, "r2_map50_H": r2}
        by_seed[name] = {(r.level, r.seed): bool(r.picked) for r in records}
    names = list(runs)
    for i, a in enumerate(names):
        for b in names[i + 1 :]:
            shared = sorted(set(by_seed[a]) & set(by_seed[b]))
            per_level = {}
            for lv in (*LEVEL_ORDER, "all"):
                keys = [s for s in shared if lv == "all" or s[0] == lv]
                if keys:
                    per_level[lv] = mcnemar_exact([by_seed[a][s] for s in keys], [by_seed[b][s] for s in keys])
            out["paired"][f"{a} vs {b}"] = per_level
    return out


def _f(v, spec=".3f") -> str:
    return "-" if v is None else format(v, spec)


def to_markdown(t: dict) -> str:
    lines = [
        "| model | occlusion | subset mask mAP@50 | mAP@50:95 | picked / N | H (%) | 95 % (Wilson) | paper H (%) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, m in t["models"].items():
        paper = PAPER_H.get(name)
        for row in m["rows"]:
            ph = "-" if paper is None else f"{paper[LEVEL_ORDER.index(row['level'])]:.2f}"
            lo, hi = row["H_ci95"]
            lines.append(
                f"| {name} | {row['level']} | {_f(row['map50'])} | {_f(row['map50_95'])} | "
                f"{row['picked']} / {row['n']} | {100 * row['H']:.2f} | {100 * lo:.1f}-{100 * hi:.1f} | {ph} |"
            )
    lines += ["", "| model | R-squared (subset mAP@50 vs H) | paper |", "|---|---|---|"]
    for name, m in t["models"].items():
        lines.append(f"| {name} | {_f(m['r2_map50_H'])} | {PAPER_R2 if name == 'gda' else '-'} |")
    lines += [
        "",
        "| failures | occlusion | " + " | ".join(FAILURE_CLASSES) + " | trials rerun |",
        "|---|---|" + "---|" * (len(FAILURE_CLASSES) + 1),
    ]
    for name, m in t["models"].items():
        for row in m["rows"]:
            lines.append(
                f"| {name} | {row['level']} | "
                + " | ".join(str(row["failures"][c]) for c in FAILURE_CLASSES)
                + f" | {row.get('rerun', 0)} |"
            )
    if t["paired"]:
        lines += ["", "| paired (same seeds) | occlusion | only first picked | only second picked | exact McNemar p |",
                  "|---|---|---|---|---|"]  # fmt: skip
        for pair, per_level in t["paired"].items():
            for lv, r in per_level.items():
                lines.append(f"| {pair} | {lv} | {r['a_only']} | {r['b_only']} | {r['p_value']:.3f} |")
    return "\n".join(lines) + "\n"


def plot(t: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    fig, ax = plt.subplots(figsize=(6, 4))
    x = range(len(LEVEL_ORDER))
    for name, m in t["models"].items():
        rows = {r["level"]: r for r in m["rows"]}
        xs = [i for i, lv in enumerate(LEVEL_ORDER) if lv in rows]
        hs = [100 * rows[LEVEL_ORDER[i]]["H"] for i in xs]
        err = [
            [max(0.0, 100 * (rows[LEVEL_ORDER[i]]["H"] - rows[LEVEL_ORDER[i]]["H_ci95"][0])) for i in xs],
            [max(0.0, 100 * (rows[LEVEL_ORDER[i]]["H_ci95"][1] - rows[LEVEL_ORDER[i]]["H"])) for i in xs],
        ]
        line = ax.errorbar(xs, hs, yerr=err, marker="o", capsize=3, label=f"{name} (ours)")
        if name in PAPER_H:
            ax.plot(list(x), PAPER_H[name], ls="--", marker="s", color=line[0].get_color(), alpha=0.6,
                    label=f"{name} (paper)")  # fmt: skip
    ax.set(xticks=list(x), xticklabels=list(LEVEL_ORDER), ylabel="harvest success H (%)", ylim=(0, 105),
           xlabel="occlusion level", title="Harvest success vs occlusion (95 % Wilson intervals)")  # fmt: skip
    ax.legend(fontsize=8)
    fig.tight_layout()
    out.mkdir(parents=True, exist_ok=True)
    paths.append(out / "table3_h_vs_occlusion.png")
    fig.savefig(paths[-1], dpi=120)
    plt.close(fig)
    have_map = [(n, m) for n, m in t["models"].items() if any(r["map50"] is not None for r in m["rows"])]
    if have_map:
        fig, ax = plt.subplots(figsize=(5, 4))
        for name, m in have_map:
            pts = [(r["map50"], 100 * r["H"]) for r in m["rows"] if r["map50"] is not None]
            ax.scatter(*zip(*pts, strict=True), label=f"{name} (R² {_f(m['r2_map50_H'], '.3f')})")
        ax.set(xlabel="occlusion-subset mask mAP@50", ylabel="H (%)", title="Segmentation vs harvesting")
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out / "table3_r2.png")
        fig.savefig(paths[-1], dpi=120)
        plt.close(fig)
    return paths


def _pairs(items: list[str] | None, what: str) -> dict[str, str]:
    out = {}
    for it in items or []:
        name, sep, value = it.partition("=")
        if not sep or not name or not value:
            raise SystemExit(f"{what}: expected NAME=VALUE, got {it!r}")
        out[name] = value
    return out


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--run", action="append", metavar="NAME=DIR", required=True,
        help="an experiment run dir with trials.jsonl; NAME gda / yolo11n shows the paper's numbers beside it",
    )  # fmt: skip
    p.add_argument(
        "--eval", type=Path, action="append",
        help="harvest eval results.json with the occlusion subsets (repeatable: one per model is fine)",
    )  # fmt: skip
    p.add_argument("--eval-name", action="append", metavar="NAME=EVAL_MODEL", help="which eval model a run used")
    p.add_argument("-o", "--out", type=Path, default=Path("runs/table3"), help="output folder (md, json, png)")


def register_table3(subparsers) -> None:
    p = subparsers.add_parser(
        "table3",
        help="the paper's Table III from experiment runs (H with Wilson intervals, R-squared, McNemar, plots)",
        description=__doc__.split("\n\n")[0],
    )
    _add_arguments(p)
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    runs, reruns = {}, {}
    for name, d in _pairs(args.run, "--run").items():
        path = Path(d) / "trials.jsonl"
        if not path.is_file():
            raise SystemExit(f"--run {name}: no trials.jsonl in {d}")
        records = TrialLog(path).load()
        for r in records:  # recorded runs are classified by this version's rules, like `report`
            r.failure_class = classify(r)
        runs[name] = records
        reruns[name] = TrialLog(path).reruns()
    maps = {n: _subset_map(args.eval, e) for n, e in _pairs(args.eval_name, "--eval-name").items()}
    t = build_table3(runs, maps, reruns)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table3.json").write_text(json.dumps(t, indent=2, allow_nan=False))
    md = to_markdown(t)
    (args.out / "table3.md").write_text(md)
    plot(t, args.out)
    print(md)
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="harvest table3", description=__doc__.split("\n\n")[0])
    _add_arguments(p)
    return _run(p.parse_args(argv))
