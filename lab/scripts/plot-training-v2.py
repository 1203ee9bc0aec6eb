#!/usr/bin/env python3
"""Validation mask mAP of both v2 models across the four training phases (lab/training/v2, v2-continued, v2-480,
v2-close): one plot, the phases marked.

python lab/scripts/plot-training-v2.py      # writes lab/training/v2-close/val_curves.png
"""

import csv

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

# (folder, first epoch number of the phase minus one, label at its start)
PHASES = (
    ("v2", 0, "1: 320, from scratch"),
    ("v2-continued", 40, "2: 320, lr0 0.002"),
    ("v2-480", 60, "3: 480"),
    ("v2-close", 64, "4: 480 + close range"),
)

fig, axes = plt.subplots(1, 2, figsize=(12, 4))
for m, label, c in [("gda-yolo11n", "GDA", "tab:orange"), ("yolo11n", "B", "tab:blue")]:
    xs, m50, m5095 = [], [], []
    for phase, off, _ in PHASES:
        for r in csv.DictReader(open(f"lab/training/{phase}/{m}/results.csv")):
            r = {k.strip(): v for k, v in r.items()}
            xs.append(int(r["epoch"]) + off)
            m50.append(float(r["metrics/mAP50(M)"]))
            m5095.append(float(r["metrics/mAP50-95(M)"]))
    axes[0].plot(xs, m50, label=label, color=c, marker=".", ms=3)
    axes[1].plot(xs, m5095, label=label, color=c, marker=".", ms=3)
for ax, t in zip(axes, ("val mask mAP@50", "val mask mAP@50:95"), strict=True):
    lo, hi = ax.get_ylim()
    for k, (_, off, text) in enumerate(PHASES):
        if off:
            ax.axvline(off + 0.5, color="grey", ls="--", lw=0.8)
        ax.text(off + 1, lo + (hi - lo) * (0.3 + 0.07 * k), text, fontsize=7)
    ax.set_xlabel("epoch (dataset v2 val split, 200 images)")
    ax.set_title(t)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
fig.tight_layout()
fig.savefig("lab/training/v2-close/val_curves.png", dpi=90)
