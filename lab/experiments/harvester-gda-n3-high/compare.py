"""Paired comparison of the 54 high-occlusion N = 3 trials: bringup's own look (the old path) against the harvester
(this run), seed by seed, with the exact McNemar test; every discordant trial listed with what each path did.

    python lab/experiments/harvester-gda-n3-high/compare.py [OLD_RUN_DIR [NEW_RUN_DIR]]

OLD_RUN_DIR defaults to lab/experiments/nbv/gda-n3-high, NEW_RUN_DIR to this script's folder. Writes comparison.md and comparison.json into NEW_RUN_DIR.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from harvest_bringup.stats import mcnemar_exact, wilson_interval

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[2]
OLD_CANDIDATES = [REPO / "lab/experiments/nbv/gda-n3-high"]


def load(run: Path) -> dict[tuple[int, int], dict]:
    out = {}
    for line in (run / "trials.jsonl").read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            out[(r["trial"], r["seed"])] = r
    return out


def _brief(r: dict) -> str:
    iou = f"IoU {r['mask_iou']:.2f}" if r.get("mask_iou") is not None else "IoU -"
    look = r.get("look_reason") or "no look"
    return (
        f"{r['outcome']}{' (' + r['failure_class'] + ')' if r.get('failure_class') else ''}, {look}, "
        f"{r.get('views_taken', 1)} views, {iou}; {r.get('arm_failure') or ''} {r.get('detail', '')}".strip()
    )


def main(argv: list[str]) -> int:
    old_dir = Path(argv[1]) if len(argv) > 1 else next(p for p in OLD_CANDIDATES if (p / "trials.jsonl").is_file())
    new_dir = Path(argv[2]).resolve() if len(argv) > 2 else HERE
    old, new = load(old_dir.resolve()), load(new_dir)
    keys = sorted(set(old) & set(new))
    a = [bool(old[k]["picked"]) for k in keys]
    b = [bool(new[k]["picked"]) for k in keys]
    test = mcnemar_exact(a, b)
    n_old, n_new = sum(a), sum(b)
    rows = []
    for k, x, y in zip(keys, a, b, strict=True):
        if x != y:
            rows.append({"trial": k[0], "seed": k[1], "old": _brief(old[k]), "harvester": _brief(new[k])})
    lo_o, hi_o = wilson_interval(n_old, len(keys))
    lo_n, hi_n = wilson_interval(n_new, len(keys))
    md = [
        f"# N = 3, high occlusion: bringup's look ({old_dir.resolve().relative_to(REPO)}) vs the harvester "
        f"({new_dir.relative_to(REPO)})",
        "",
        f"Paired trials (same trial index and seed): {len(keys)} (old run {len(old)}, this run {len(new)}).",
        "",
        "| path | picked | H (%) | 95 % (Wilson) |",
        "|---|---|---|---|",
        f"| bringup's look (old) | {n_old} / {len(keys)} | {100 * n_old / len(keys):.2f} | "
        f"{100 * lo_o:.1f}-{100 * hi_o:.1f} |",
        f"| harvester | {n_new} / {len(keys)} | {100 * n_new / len(keys):.2f} | {100 * lo_n:.1f}-{100 * hi_n:.1f} |",
        "",
        f"Only the old path picked: {test['a_only']}; only the harvester picked: {test['b_only']}; exact McNemar "
        f"p = {test['p_value']:.3f}.",
        "",
    ]
    if rows:
        md += ["| trial | seed | old path | harvester |", "|---|---|---|---|"]
        md += [f"| {r['trial']} | {r['seed']} | {r['old']} | {r['harvester']} |" for r in rows]
    (new_dir / "comparison.md").write_text("\n".join(md) + "\n")
    summary = {"old_run": str(old_dir.resolve().relative_to(REPO)), "pairs": len(keys), "old_picked": n_old,
               "harvester_picked": n_new, "mcnemar": test, "discordant": rows}  # fmt: skip
    (new_dir / "comparison.json").write_text(json.dumps(summary, indent=2) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv))
