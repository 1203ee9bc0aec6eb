#!/usr/bin/env python3
"""Each domain-randomisation factor's effect on the real-photo check (issue 12), by leave-one-out fine-tuning.

GDA-YOLO11n v2 at epoch 40 (dataset v2, every factor on; ``lab/training/v2/gda-yolo11n/portable.pt``) is fine-tuned for
the same short schedule on small new datasets that differ only in the randomisation: every factor (``all``), none
(``none``), and every factor but one (``all,-F``). (The v1 checkpoints, which never saw the randomisation, were not
kept as ``.pt``.) The datasets share their seed, so they hold the same trees, fruits and camera poses; each factor
draws from its own random stream, so switching one off changes nothing else (tests/sim/test_domain.py). Each fine-
tuned model is exported and checked on the real photos (``harvest photo-check``): a factor helps when training on
without it lowers the check against ``all``, and hurts when that raises it. Five photos hold 132 fruits: a recall
differs from another by more than noise only beyond about +-0.06 (two binomial standard errors).

    python lab/scripts/domain-ablation.py [--variants all,none,-sun,...,+texture] [--train 160] [--epochs 3] [--out DIR]

``+SCENE`` (``SCENES``: ``+wall``, ``+sparse-wall``, ...) keeps every factor of ``all`` and draws the views from
other ranges instead (tree size, leaves, fruits, camera distance): what the picture holds rather than how it
looks. ``VARIANT#SEED`` trains the same data again with another training seed.

Resumable: each variant appends one line to ``OUT/results.jsonl`` when it is done, and a rerun skips the
variants already there. ``OUT/results.md`` is rewritten after each variant. Needs the ``[train]`` extra.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
log = logging.getLogger("domain-ablation")

FACTORS = (
    "sun", "backlight", "fruit_colour", "leaf_colour", "specular",
    "flare", "blur", "exposure", "white_balance", "colour_grading", "noise", "jpeg",
)  # fmt: skip
# factors added to the generator after the leave-one-out runs: tried by adding them
NEW_FACTORS = ("texture", "leaf_texture", "sunlit_leaves")
# Scene variants: every factor of ``all``, with the views drawn from other ranges (``harvest dataset`` flags). They
# change what is in the picture, not how it looks, so they are tried against ``all`` on the same seed.
SCENES = {
    # the real photos' view (../shared/real-citrus): a large, dense tree filling the frame, with 40-90 fruits on
    # it, not a small tree with 10-24; the camera 0.3-0.65 m from a fruit, so the fruits keep about dataset v2's
    # size in the frame (median 39 px against 50)
    "wall": [
        "--randomisation.camera-distance-m", "0.3,0.65", "--randomisation.canopy-scale", "1.3,1.7",
        "--randomisation.leaves-per-tree", "4000,5000", "--randomisation.fruits-per-tree", "40,90",
    ],
    # the same tree with 2-6 fruits: mostly foliage with nothing behind it (against the hidden fruit `wall`
    # teaches the model to expect in any leaf mass)
    "sparse-wall": [
        "--randomisation.camera-distance-m", "0.3,0.65", "--randomisation.canopy-scale", "1.3,1.7",
        "--randomisation.leaves-per-tree", "4000,5000", "--randomisation.fruits-per-tree", "2,6",
    ],
    # the same tree with 2-90 fruits: some leaf masses hide fruit, many hide none
    "mixed-wall": [
        "--randomisation.camera-distance-m", "0.3,0.65", "--randomisation.canopy-scale", "1.3,1.7",
        "--randomisation.leaves-per-tree", "4000,5000", "--randomisation.fruits-per-tree", "2,90",
    ],
    # dataset v2's trees from 0.5-1.0 m: its fruit smaller in the frame (the photos' fruit below the training
    # width are the ones missed, docs/real-photo-check.md), without the dense tree's crowd of hidden fruit
    "far": ["--randomisation.camera-distance-m", "0.5,1.0"],
    # the `wall` tree from 0.6-1.3 m: the fruits half as wide as dataset v2's (median 29 px) at the check's scale
    "far-wall": [
        "--randomisation.camera-distance-m", "0.6,1.3", "--randomisation.canopy-scale", "1.3,1.7",
        "--randomisation.leaves-per-tree", "4000,5000", "--randomisation.fruits-per-tree", "40,90",
    ],
    # not a view but a label policy: dataset v2's views with only the fruit at most 80 % hidden labelled (v2: 95 %).
    # The dense trees showed that labels of deeply hidden fruit teach the model to box bare foliage.
    "hidden-80": ["--labels.max-occlusion-ratio", "0.8"],
    "hidden-65": ["--labels.max-occlusion-ratio", "0.65"],  # the same, at most 65 % hidden
    # not a view but the peel's colour range: the photos' most fruit-like false positives are yellow-green sunlit
    # leaves, the colour of dataset v2's unripe fruit (the photo check's contact sheets). Only yellow-orange to deep
    # orange peel, the same draws mapped into ripeness [0.5, 1]
    "ripe": ["--randomisation.domain.fruit-ripeness-min", "0.5"],
    # both: ripe peel and sunlit yellow-green leaves (the opt-in `sunlit_leaves` factor)
    "ripe-sunlit": [
        "--randomisation.domain.fruit-ripeness-min", "0.5", "--randomisation.domain.factors", "all,-texture,sunlit_leaves",
    ],
}  # fmt: skip
LABEL_SCENES = {"hidden-80", "hidden-65"}  # the scenes that change the label policy, not the views
APPEARANCE_SCENES = {"ripe", "ripe-sunlit"}  # the scenes that change the colours, not the views or labels
# The start of every variant: the epoch-40 GDA v2 weights (the first variants name the installed model's path,
# services/perception/.../models/gda-yolo11n.pt, which held these weights then). The installed model has been
# replaced since, so a default pointing at it would start new variants elsewhere, incomparable with the table.
# The checkpoint is not committed: `bash lab/scripts/train-models-v2.sh` writes it (40 epochs at 320 from scratch).
START_PT = REPO / "lab/training/v2/gda-yolo11n/portable.pt"
FRUIT_PX = 50.0  # the v2 training fruit width in a 640x480 frame (docs/real-photo-check.md): the same for all


def _harvest() -> str:
    return shutil.which("harvest") or str(Path(sys.executable).with_name("harvest"))


def _run(cmd: list[str], log_file: Path) -> None:
    log.info("$ %s", " ".join(cmd))
    with log_file.open("a") as f:
        f.write("$ " + " ".join(cmd) + "\n")
        f.flush()
        done = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=REPO, env=os.environ.copy())
    if done.returncode:
        raise RuntimeError(f"{cmd[1]} failed ({done.returncode}); see {log_file}")


def _split(variant: str) -> tuple[str, int]:
    """``all#2`` -> ("all", training seed 2): the same data trained again, to measure run-to-run noise."""
    name, _, seed = variant.partition("#")
    return name, int(seed or 0)


def _spec(variant: str) -> str:
    """The ``--domain`` spec of a variant. ``all`` is the twelve factors of dataset v2; ``+texture`` adds the
    factor made after this ablation's first runs, so those rows stay comparable."""
    name, _ = _split(variant)
    flags = SCENES.get(name.lstrip("+"), [])
    if "--randomisation.domain.factors" in flags:  # a scene that also names its factors (the last flag wins)
        return flags[flags.index("--randomisation.domain.factors") + 1]
    if name in ("all", "none") or name.lstrip("+") in SCENES:
        return {"none": "none"}.get(name, "all,-texture")
    return f"all,-texture,{name.lstrip('+')}" if name.startswith("+") else f"all,-texture,{name}"


def _table(rows: list[dict]) -> str:
    base = next((r for r in rows if r["variant"] == "all"), None)
    lines = [
        "| variant | factors left out | recall / precision at conf 0.25 | best recall at P >= 0.5 | AP@50 "
        "| delta best recall vs all | delta AP@50 vs all |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        d_rec = d_ap = ""
        if base is not None and r is not base:
            d_rec = f"{r['best_recall_at_p50'] - base['best_recall_at_p50']:+.3f}"
            d_ap = f"{r['ap50'] - base['ap50']:+.3f}"
        name, seed = _split(r["variant"])
        left_out = {"all": "(none)", "none": "all twelve"}.get(name, name.lstrip("-"))
        if name.startswith("+"):
            left_out = f"(none; {name[1:]} {'views' if name[1:] in SCENES else 'added'})"
        if seed:
            left_out += f" (training seed {seed})"
        lines.append(
            f"| {r['variant']} | {left_out} | {r['recall']:.3f} / {r['precision']:.3f} | {r['best_recall_at_p50']:.3f} "
            f"| {r['ap50']:.3f} | {d_rec} | {d_ap} |"
        )
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--variants", default="all,none," + ",".join(f"-{f}" for f in FACTORS))
    ap.add_argument("--train", type=int, default=160, help="training images per variant")
    ap.add_argument("--val", type=int, default=16, help="validation images per variant")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--imgsz", type=int, default=320)
    ap.add_argument("--seed", type=int, default=11, help="dataset seed (not the v2 dataset's 0: new scenes)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--weights", type=Path, default=START_PT, help="the checkpoint every variant starts from (default: %(default)s)"
    )
    ap.add_argument("--photos", type=Path, default=REPO.parent / "shared/real-citrus")
    ap.add_argument("--out", type=Path, default=REPO / "lab/training/ablation")
    ap.add_argument("--work", type=Path, default=REPO / "runs/ablation", help="datasets and runs (not committed)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")
    args.out.mkdir(parents=True, exist_ok=True)
    args.work.mkdir(parents=True, exist_ok=True)
    results = args.out / "results.jsonl"
    done = (
        {json.loads(line)["variant"]: json.loads(line) for line in results.read_text().splitlines()}
        if (results.is_file())
        else {}
    )
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    for v in variants:
        name, _ = _split(v)
        if name not in ("all", "none") and not (
            (name.startswith("-") and name[1:] in FACTORS)
            or (name.startswith("+") and (name[1:] in NEW_FACTORS or name[1:] in SCENES))
        ):
            known, new = ", ".join(FACTORS), ", ".join((*NEW_FACTORS, *SCENES))
            ap.error(f"unknown variant {v!r}: all, none, -FACTOR ({known}) or +FACTOR/+SCENE ({new}), #SEED optional")
    weights = args.weights
    harvest = _harvest()
    for v in variants:
        if v in done:
            log.info("%s: done before, skipped", v)
            continue
        t0 = time.monotonic()
        base, train_seed = _split(v)
        name = base if base in ("all", "none") else ("plus-" + base[1:] if base[0] == "+" else "no-" + base[1:])
        data, logf = args.work / f"data-{name}", args.work / f"{name}.log"
        run_id = f"gda-{name}" + (f"-seed{train_seed}" if train_seed else "")
        if not (data / "READY").is_file():  # a training-seed repeat reuses its variant's data
            _run(
                [harvest, "dataset", "--out-dir", str(data), "--seed", str(args.seed), "--n-train", str(args.train),
                 "--n-val", str(args.val), "--n-test", "4", "--subset-crops-per-class", "1", "--subset-copies", "1",
                 "--randomisation.domain.factors", _spec(v), *SCENES.get(base.lstrip("+"), []), "--no-progress"],
                logf,
            )  # fmt: skip
        t_data = time.monotonic()
        _run(
            [harvest, "train", "--model", "GDA", "--weights", str(weights), "--data", str(data / "data.yaml"),
             "--model-id", run_id, "--epochs", str(args.epochs), "--imgsz", str(args.imgsz), "--close-mosaic", "1",
             "--threads", str(args.threads), "--project", str(args.work / "train"), "--exist-ok", "true",
             "--plots", "false", "--seed", str(train_seed)],
            logf,
        )  # fmt: skip
        t_train = time.monotonic()
        onnx = args.work / f"{run_id}.onnx"
        _run(
            [harvest, "export", str(args.work / "train" / run_id / "weights/last.pt"), "--output", str(onnx),
             "--model-id", run_id, "--imgsz", str(args.imgsz)],
            logf,
        )  # fmt: skip
        check = args.work / f"check-{run_id}"
        _run(
            [harvest, "photo-check", str(args.photos), "--model", str(onnx), "-o", str(check), "--no-progress",
             "--fruit-px", str(FRUIT_PX)],
            logf,
        )  # fmt: skip
        [m] = json.loads((check / "photo_check.json").read_text())
        row = {
            "variant": v,
            "factors": _spec(v),
            **({"scene": SCENES[base[1:]]} if base[1:] in SCENES else {}),
            "recall": m["recall"],
            "precision": m["precision"],
            "best_recall_at_p50": m["best_recall_at_min_precision"] or 0.0,
            "ap50": m["ap50"],
            "train_seed": train_seed,
            "train_images": args.train,
            "epochs": args.epochs,
            "imgsz": args.imgsz,
            "minutes": {
                "dataset": round((t_data - t0) / 60, 2),
                "train": round((t_train - t_data) / 60, 2),
                "export_check": round((time.monotonic() - t_train) / 60, 2),
            },
            "started_from": str(weights.relative_to(REPO) if weights.is_relative_to(REPO) else weights),
        }
        with results.open("a") as f:
            f.write(json.dumps(row) + "\n")
        done[v] = row
        (args.out / "results.md").write_text(
            "# Domain-randomisation factors: leave-one-out fine-tuning, the real-photo check\n\n"
            f"`python lab/scripts/domain-ablation.py` ({args.train} training images per variant, seed {args.seed}, "
            f"{args.epochs} epochs at {args.imgsz} from {weights.name}, photo check on "
            f"{args.photos.name}).\n\n" + _table(list(done.values()))
        )
        log.info("%s: %s", v, row)
    return 0


if __name__ == "__main__":
    sys.exit(main())
