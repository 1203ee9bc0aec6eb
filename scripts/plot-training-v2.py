#!/usr/bin/env python3
"""Validation mask mAP of both v2 models across the training phases (training/v2, training/v2-continued): one plot.

python scripts/plot-training-v2.py      # writes training/v2-continued/val_curves.png
"""

import csv

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

fig, axes = plt.subplots(1, 2, figsize=(11, 4))
for m, label, c in [("gda-yolo11n", "GDA", "tab:orange"), ("yolo11n", "B", "tab:blue")]:
    xs, m50, m5095 = [], [], []
    for phase, off in (("v2", 0), ("v2-continued", 40)):
        for r in csv.DictReader(open(f"training/{phase}/{m}/results.csv")):
            r = {k.strip(): v for k, v in r.items()}
            xs.append(int(r["epoch"]) + off)
            m50.append(float(r["metrics/mAP50(M)"]))
            m5095.append(float(r["metrics/mAP50-95(M)"]))
    axes[0].plot(xs, m50, label=label, color=c)
    axes[1].plot(xs, m5095, label=label, color=c)
for ax, t in zip(axes, ("val mask mAP@50", "val mask mAP@50:95"), strict=True):
    ax.axvline(40.5, color="grey", ls="--", lw=0.8)
    ax.text(41, ax.get_ylim()[0] + 0.02, "phase 2: lr0 0.002, no warm-up", fontsize=8)
    ax.set_xlabel("epoch (320 px, dataset v2)")
    ax.set_title(t)
    ax.grid(alpha=0.3)
    ax.legend()
fig.tight_layout()
fig.savefig("training/v2-continued/val_curves.png", dpi=90)
