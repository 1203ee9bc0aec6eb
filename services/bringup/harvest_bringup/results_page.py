"""The results page (docs/results.md) and the README's Measured table, written from the committed results in lab/.

Every figure on the page comes from a results file of the installed models or a committed experiment run; the
page says which file and which command made it. ``harvest results`` (``make results``) rewrites both; with
``--check`` it writes nothing and exits 1 when a file would change (tests/bringup/test_results_page.py runs it).
"""

from __future__ import annotations

import argparse
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["MEASURED_BEGIN", "MEASURED_END", "Results", "load", "main", "measured_table", "outputs", "page"]

MEASURED_BEGIN = "<!-- measured:begin (written by `harvest results` from lab/; do not edit by hand) -->"
MEASURED_END = "<!-- measured:end -->"
MODELS = ("gda-yolo11n", "yolo11n")
NAMES = {"gda-yolo11n": "GDA-YOLO11n", "yolo11n": "YOLO11n (baseline B)"}
SHORT = {"gda-yolo11n": "gda", "yolo11n": "yolo11n"}  # the run names of Table III
LEVELS = ("zero", "low", "medium", "high")
SUBSETS = ("test", "zero", "low", "medium", "high", "close")

# The installed models' records (lineage: their model cards) and the committed closed-loop runs.
EVAL = "lab/training/v2-close/eval/{m}-results.json"
EVAL_INT8 = "lab/training/v2-close/eval/{m}-int8-results.json"
PHOTO = "lab/training/v2-close/photo-check-{m}.md"
TABLE3 = "lab/experiments/table3"
NBV = (
    ("GDA, high occlusion", "lab/experiments/nbv/n1-vs-n3"),
    ("GDA, zero and low occlusion", "lab/experiments/nbv/n1-vs-n3-zero-low"),
    ("oracle masks, high occlusion", "lab/experiments/nbv/oracle-n1-vs-n3"),
)
# whole-tree runs through the harvester: (what the trees are, the run's folder)
TREES = (
    ("5 trees x 6 fruits, all in the home view", "lab/experiments/harvester-trees-model"),
    (
        "5 trees x 12 fruits wider than the home view, scan home / left / right",
        "lab/experiments/harvester-whole-tree-wide",
    ),
)
BENCHMARKS = "lab/benchmarks"

COMMANDS = {
    "eval": "harvest eval --model gda-yolo11n=<onnx> --model yolo11n=<onnx> --data data/citrus-amodal-v2/data.yaml "
    "--subsets-root data/citrus-amodal-v2/occlusion --subset close=data/citrus-close/data.yaml",
    "table3": "harvest demo --trials-per-level 54 --seed 100 --model <onnx> --input-size depth --run-dir "
    "lab/experiments/table3/<run> --rerun-classes timeout (and --perception oracle); then harvest table3 --run "
    "gda=... --run yolo11n=... --run oracle=... --eval <eval json> ... -o lab/experiments/table3",
    "photo": "harvest photo-check <photos> --model <onnx>",
    "nbv": "harvest demo --views 3 ... --run-dir lab/experiments/nbv/<run>; harvest table3 --run n1=... --run n3=...",
    "lab/experiments/harvester-trees-model": "harvest run-tree --perception model --trees 5 --fruits 6 --seed 0",
    "lab/experiments/harvester-whole-tree-wide": "harvest run-tree --perception model --trees 5 --fruits 12 --seed 0 "
    "--fruit-box wide --scan home,left,right",
}


@dataclass
class Results:
    """What the page is written from, each entry with the repository-relative path it was read from."""

    eval: dict[str, dict] = field(default_factory=dict)
    eval_int8: dict[str, dict] = field(default_factory=dict)
    photo: dict[str, dict] = field(default_factory=dict)
    table3: dict = field(default_factory=dict)
    table3_runs: dict[str, dict] = field(default_factory=dict)
    nbv: list[tuple[str, str, dict]] = field(default_factory=list)
    trees: list = field(default_factory=list)  # (label, run folder, results.json)
    sources: list[str] = field(default_factory=list)


def _json(repo: Path, rel: str, res: Results) -> dict:
    res.sources.append(rel)
    return json.loads((repo / rel).read_text())


def _photo_check(text: str) -> dict:
    """The model row of a `harvest photo-check` report: recall, precision, best recall at P >= 0.5, AP@50."""
    head = text.splitlines()[0]
    rows = [ln for ln in text.splitlines() if ln.startswith("| ") and ".onnx" in ln]
    if not rows:
        raise ValueError("no model row in the photo-check report")
    cells = [c.strip() for c in rows[0].strip("|").split("|")]
    photos = re.search(r"(\d+) photos, (\d+) labelled fruits", head)
    return {
        "model": cells[0],
        "recall": float(cells[1]),
        "precision": float(cells[2]),
        "best_recall_p50": float(cells[3]),
        "ap50": float(cells[4]),
        "photos": int(photos.group(1)) if photos else None,
        "fruits": int(photos.group(2)) if photos else None,
    }


def load(repo: Path) -> Results:
    """Read every committed results file the page shows."""
    res = Results()
    for m in MODELS:
        res.eval[m] = {r["dataset"]: r for r in _json(repo, EVAL.format(m=m), res)["results"] if r["model"] == m}
        int8 = _json(repo, EVAL_INT8.format(m=m), res)["results"]
        res.eval_int8[m] = {r["dataset"]: r for r in int8 if r["model"] == f"{m}.int8"}
        rel = PHOTO.format(m=m)
        res.sources.append(rel)
        res.photo[m] = _photo_check((repo / rel).read_text())
    res.table3 = _json(repo, f"{TABLE3}/table3.json", res)
    for name in ("gda-yolo11n-depth", "yolo11n-depth", "oracle"):
        res.table3_runs[name] = _json(repo, f"{TABLE3}/{name}/run.json", res)
    for label, rel in NBV:
        res.nbv.append((label, rel, _json(repo, f"{rel}/table3.json", res)))
    for label, rel in TREES:
        if (repo / rel / "results.json").is_file():
            res.trees.append((label, rel, _json(repo, f"{rel}/results.json", res)))
    return res


def _f3(x: float | None) -> str:
    return "-" if x is None else f"{x:.3f}"


def _pct(x: float) -> str:
    return f"{100 * x:.0f}"


def _rows(t3: dict, name: str) -> dict[str, dict]:
    return {r["level"]: r for r in t3["models"][name]["rows"]}


def _h_levels(t3: dict, name: str) -> str:
    rows = _rows(t3, name)
    return " / ".join(_pct(rows[lv]["H"]) for lv in LEVELS if lv in rows)


def _picked(t3: dict, name: str) -> tuple[int, int]:
    rows = t3["models"][name]["rows"]
    return sum(r["picked"] for r in rows), sum(r["n"] for r in rows)


def measured_table(res: Results) -> str:
    """The README's Measured table (every row from a file in lab/), markers included."""
    t3 = res.table3
    g, b = SHORT["gda-yolo11n"], SHORT["yolo11n"]
    gp, gn = _picked(t3, g)
    bp, _ = _picked(t3, b)
    op, on = _picked(t3, "oracle")
    oracle = "100 %" if op == on else f"{_h_levels(t3, 'oracle')} %"
    ev = res.eval
    maps = {m: " / ".join(_f3(ev[m][s]["mask"]["map50"]) for s in ("test", "high", "close")) for m in MODELS}
    ph = res.photo
    lines = [
        MEASURED_BEGIN,
        "| what | figure | source |",
        "|---|---|---|",
        f"| harvest success H, Table III protocol, 54 trials per level (zero / low / medium / high occlusion) | "
        f"GDA {_h_levels(t3, g)} % ({gp} of {gn}), baseline YOLO11n {_h_levels(t3, b)} % ({bp}), oracle masks "
        f"{oracle} | [docs/results.md](docs/results.md#table-iii-closed-loop-harvest-success) |",
        f"| GDA-YOLO11n vs YOLO11n, amodal mask mAP@50: test set / high-occlusion subset / close-range test | "
        f"{maps['gda-yolo11n']} vs {maps['yolo11n']} | [docs/results.md](docs/results.md#table-ii-amodal-masks) |",
        f"| real-photo check (`harvest photo-check`, {ph['gda-yolo11n']['photos']} orchard photos, "
        f"{ph['gda-yolo11n']['fruits']} fruits), best recall at precision >= 0.5 | GDA "
        f"{_f3(ph['gda-yolo11n']['best_recall_p50'])}, YOLO11n {_f3(ph['yolo11n']['best_recall_p50'])} | "
        f"[docs/results.md](docs/results.md#real-photo-check) |",
    ]
    for label, _rel, t in res.trees:
        lines.append(
            f"| whole trees through the harvester (`harvest run-tree`, {label}) | {t['n_found']} of "
            f"{t['n_fruits']} fruits found, {t['n_picked']} picked; {t['per_min_sim']:.1f} picked per sim minute, "
            f"{t['per_min_wall']:.1f} per wall minute | [docs/results.md](docs/results.md#whole-trees) |"
        )
    lines.append(MEASURED_END)
    return "\n".join(lines)


def _table_i(res: Results) -> list[str]:
    from harvest_perception.train.architectures import architecture

    out = [
        "## Table I: the two architectures",
        "",
        "Parameters and GFLOPs at 640x640 of the fused models (Ultralytics 8.4 counting), beside the paper's (Ultralytics",
        "8.3); T: onnxruntime CPU inference per image at the models' input 480 inside the validator, batch 1, on a",
        "shared 2-core CPU (not a speed benchmark: the machine ran other jobs).",
        "",
        "| model | Table I row | params (M) | paper | GFLOPs | paper | T test set (ms) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in MODELS:
        r, a = res.eval[m]["test"], architecture(m)
        out.append(
            f"| {NAMES[m]} | {a.row} | {r['params'] / 1e6:.2f} | {a.paper_params_m:.2f} | {r['gflops_640']:.1f} | "
            f"{a.paper_gflops:.1f} | {r['inference_ms']:.1f} |"
        )
    return out


def _table_ii(res: Results) -> list[str]:
    out = [
        "## Table II: amodal masks",
        "",
        "Ultralytics' validator (conf 0.001, IoU 0.7) on the exported ONNX files; P and R at the max-F1 confidence.",
        "Test split of dataset v2 (100 images); boxes in brackets.",
        "",
        "| model | P | R | mask mAP@50 | mask mAP@50:95 | (box mAP@50) | (box mAP@50:95) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in MODELS:
        r = res.eval[m]["test"]
        mk, bx = r["mask"], r["box"]
        out.append(
            f"| {NAMES[m]} | {_f3(mk['precision'])} | {_f3(mk['recall'])} | {_f3(mk['map50'])} | "
            f"{_f3(mk['map50_95'])} | ({_f3(bx['map50'])}) | ({_f3(bx['map50_95'])}) |"
        )
    out += [
        "",
        "INT8 (`*.int8.onnx`, post-training quantisation of the same weights), mask mAP@50 on the test set and the",
        "high subset, beside the float model in the same `harvest eval` run:",
        "",
        "| model | float test | INT8 test | float high | INT8 high |",
        "|---|---|---|---|---|",
    ]
    for m in MODELS:
        f, q = res.eval[m], res.eval_int8[m]
        out.append(
            f"| {NAMES[m]} | {_f3(f['test']['mask']['map50'])} | {_f3(q['test']['mask']['map50'])} | "
            f"{_f3(f['high']['mask']['map50'])} | {_f3(q['high']['mask']['map50'])} |"
        )
    return out


def _subsets(res: Results) -> list[str]:
    g, b = res.eval["gda-yolo11n"], res.eval["yolo11n"]
    out = [
        "## The occlusion subsets",
        "",
        "Amodal mask mAP@50 and mAP@50:95 by occlusion subset (60 images each: 20 test crops x 3 augmentations, as",
        "the paper's Sec. III-A) and on the close-range test set (`data/citrus-close`, the harvest camera's",
        "pre-grasp view); instances per set in brackets.",
        "",
        "| set | GDA mAP@50 | B mAP@50 | GDA - B | GDA mAP@50:95 | B mAP@50:95 |",
        "|---|---|---|---|---|---|",
    ]
    for s in SUBSETS:
        if s not in g or s not in b:
            continue
        gm, bm = g[s]["mask"], b[s]["mask"]
        out.append(
            f"| {s} ({g[s]['instances']}) | {_f3(gm['map50'])} | {_f3(bm['map50'])} | "
            f"{gm['map50'] - bm['map50']:+.3f} | {_f3(gm['map50_95'])} | {_f3(bm['map50_95'])} |"
        )
    return out


def _table_iii(res: Results) -> list[str]:
    t3 = res.table3
    paper = t3["paper"]["H"]
    run = res.table3_runs["gda-yolo11n-depth"]
    out = [
        "## Table III: closed-loop harvest success",
        "",
        f"The paper's protocol in simulation: {run['trials_per_level']} trials per occlusion level, seed "
        f"{run['seed']}, the same scenes",
        f"for every model; perception picks its input size per frame from the depth (`--input-size "
        f"{run.get('input_size', '-')}`). H with its",
        "Wilson 95 % interval; the subset mAP@50 is Table II's run.",
        "",
        "| model | occlusion | subset mask mAP@50 | picked / N | H (%) | 95 % interval | paper H (%) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, m in (("gda", "gda-yolo11n"), ("yolo11n", "yolo11n"), ("oracle", None)):
        label = NAMES[m] if m else "oracle masks"
        for lv in LEVELS:
            r = _rows(t3, name)[lv]
            lo, hi = r["H_ci95"]
            ph = paper.get(name)
            ph_s = "-" if ph is None else f"{ph[LEVELS.index(lv)]:.2f}"
            out.append(
                f"| {label} | {lv} | {_f3(r['map50'])} | {r['picked']} / {r['n']} | {100 * r['H']:.2f} | "
                f"{100 * lo:.1f}-{100 * hi:.1f} | {ph_s} |"
            )
    pair = t3["paired"]["gda vs yolo11n"]["all"]
    out += [
        "",
        f"R-squared between subset mAP@50 and H: GDA {t3['models']['gda']['r2_map50_H']:.3f}, YOLO11n "
        f"{t3['models']['yolo11n']['r2_map50_H']:.3f} (paper, GDA: {t3['paper']['r2_gda']}).",
        f"With H at {min(100 * r['H'] for n in ('gda', 'yolo11n') for r in t3['models'][n]['rows']):.0f} % or more on every level, there is little spread left for it to fit.",
        f"Paired on the same seeds, GDA against YOLO11n over all {pair['pairs']} trials: {pair['a_only']} "
        f"picked by GDA only,",
        f"{pair['b_only']} by YOLO11n only (exact McNemar p {pair['p_value']:.3f}).",
        "",
        f"Runs: `{TABLE3}/<run>/` (trials.jsonl, run.json, results.json); the table with the failure classes and",
        f"the paired tests per level: `{TABLE3}/table3.md`.",
    ]
    return out


def _photo(res: Results) -> list[str]:
    p = res.photo["gda-yolo11n"]
    out = [
        "## Real-photo check",
        "",
        f"{p['photos']} orchard photos, {p['fruits']} labelled fruits, scaled so the fruit width matches the training",
        "renders; operating confidence 0.25, box IoU >= 0.5 (`docs/real-photo-check.md`).",
        "",
        "| model | recall | precision | best recall at P >= 0.5 | AP@50 |",
        "|---|---|---|---|---|",
    ]
    for m in MODELS:
        q = res.photo[m]
        out.append(
            f"| {NAMES[m]} | {_f3(q['recall'])} | {_f3(q['precision'])} | {_f3(q['best_recall_p50'])} | "
            f"{_f3(q['ap50'])} |"
        )
    return out


def _nbv(res: Results) -> list[str]:
    out = [
        "## Next-best view",
        "",
        "The same seeds with one view (N = 1) and with up to three views (N = 3, `docs/next-best-view.md`); paired",
        "exact McNemar over the trials of the levels run. These runs used the GDA model of their day (the file at",
        "`services/perception/harvest_perception/models/gda-yolo11n.onnx` when they ran, `lab/training/v2`), not",
        "the installed one.",
        "",
        "| comparison | level | N = 1 picked | N = 3 picked | only N = 1 | only N = 3 | exact McNemar p | record |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for label, rel, d in res.nbv:
        n1, n3 = _rows(d, "n1"), _rows(d, "n3")
        paired = d["paired"]["n1 vs n3"]
        for lv in LEVELS:
            if lv not in n1 or lv not in n3:
                continue
            pp = paired.get(lv, {})
            out.append(
                f"| {label} | {lv} | {n1[lv]['picked']} / {n1[lv]['n']} | {n3[lv]['picked']} / {n3[lv]['n']} | "
                f"{pp.get('a_only', '-')} | {pp.get('b_only', '-')} | "
                f"{'-' if 'p_value' not in pp else format(pp['p_value'], '.3f')} | `{rel}` |"
            )
    return out


def _trees(res: Results) -> list[str]:
    out = ["## Whole trees", ""]
    if not res.trees:
        return [*out, "No committed run (" + ", ".join(f"`{rel}`" for _, rel in TREES) + ").", ""]
    out += [
        "The harvester picks each seeded tree (mode tree, the GDA model) until its scan and rescan find nothing more;",
        "a fruit counts as found when the harvester's map holds a fruit within its radius + 3 cm (`docs/experiment.md`).",
        "",
        "| trees | fruits | in the home view | found | picked | attempts | picked per sim minute | per wall minute | "
        "run |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, rel, t in res.trees:
        out.append(
            f"| {label} | {t['n_fruits']} | {t['n_in_view']} | {t['n_found']} | {t['n_picked']} | {t['attempts']} | "
            f"{t['per_min_sim']:.1f} | {t['per_min_wall']:.1f} | `{rel}` |"
        )
    out += ["", "Commands:", ""]
    out += [f"- `{COMMANDS[rel]}`" for _, rel, _ in res.trees]
    return [*out, ""]


def _speed() -> list[str]:
    return [
        "## Speed",
        "",
        "The validator's inference time per image is in Table I (a loaded machine). Each service's speed is measured",
        "by `make bench` (`benchmarks/bench_<topic>.py`, ratios to a baseline of the same run), with the figures and",
        f"their commands in docs/perception.md, docs/backends.md and docs/harvester.md; raw logs in `{BENCHMARKS}/`.",
    ]


def page(res: Results) -> str:
    """docs/results.md."""
    lines = [
        "# Results",
        "",
        "What the installed models (`services/perception/harvest_perception/models/`, training lineage in their",
        "cards) and the code give, beside the paper's figures where it has them. Written by `harvest results`",
        "(`make results`) from the committed results files listed at the end; do not edit by hand. Machine: a",
        "2-core CPU, no GPU. Earlier models and runs: the CHANGELOG and `lab/` (`lab/README.md`).",
        "",
        *_table_i(res),
        "",
        *_table_ii(res),
        "",
        *_subsets(res),
        "",
        *_table_iii(res),
        "",
        *_photo(res),
        "",
        *_nbv(res),
        "",
        *_trees(res),
        "",
        *_speed(),
        "",
        "## Sources and commands",
        "",
        f"- Tables I and II, the subsets: `{COMMANDS['eval']}`.",
        f"- Table III: `{COMMANDS['table3']}`.",
        f"- Real-photo check: `{COMMANDS['photo']}`.",
        f"- Next-best view: `{COMMANDS['nbv']}`.",
        "- Speed of each service: `make bench` (`benchmarks/`, logs in `lab/benchmarks/`), `docs/perception.md`.",
        "",
        "Files read:",
        "",
        *[f"- `{s}`" for s in res.sources],
        "",
    ]
    return "\n".join(lines)


def splice(text: str, block: str) -> str:
    """``text`` with the part between the Measured markers (markers included) replaced by ``block``."""
    start, end = text.find(MEASURED_BEGIN), text.find(MEASURED_END)
    if start < 0 or end < start:
        raise ValueError(f"no {MEASURED_BEGIN!r} ... {MEASURED_END!r} block")
    return text[:start] + block + text[end + len(MEASURED_END) :]


def outputs(repo: Path) -> dict[Path, str]:
    """Each generated file and the text it should have."""
    res = load(repo)
    readme = repo / "README.md"
    return {
        repo / "docs/results.md": page(res),
        readme: splice(readme.read_text(), measured_table(res)),
    }


def _repo_root() -> Path:
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / "lab").is_dir() and (d / "README.md").is_file():
            return d
    raise SystemExit("run inside the repository (no lab/ and README.md above the current folder)")


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repo", type=Path, default=None, help="repository root (default: found from the current folder)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 when a file would change")


def run(args: argparse.Namespace) -> int:
    repo = args.repo or _repo_root()
    stale = []
    for path, text in outputs(repo).items():
        current = path.read_text() if path.is_file() else None
        if current != text:
            stale.append(path)
            if not args.check:
                path.write_text(text)
    for path in stale:
        print(f"{'stale' if args.check else 'wrote'}: {path.relative_to(repo)}")
    return 1 if (args.check and stale) else 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "results",
        help="write docs/results.md and the README's Measured table from the committed results in lab/",
        description=__doc__.split("\n\n")[0],
    )
    _add_arguments(p)
    p.set_defaults(func=run)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="harvest results", description=__doc__.split("\n\n")[0])
    _add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
