#!/usr/bin/env python3
"""The renders against the photos: GDA's synthetic test set against the real-photo check, for every training phase
of models v2 (issue 12), one point per checkpoint measured on both. The goal's corner (test >= 0.85, photos >= 0.6)
is shaded; no phase has reached it.

python lab/scripts/plot-phases.py      # writes docs/phases-renders-vs-photos.png

The test set's mask mAP@50 is read from each phase's committed `harvest eval` output; the photo check's best
recall at P >= 0.5 is copied from the committed photo-check tables named beside it (one view, and `--tta` where
it was run).
"""

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

REPO = Path(__file__).resolve().parents[2]
# (label, eval json under lab/training/, photos one view, photos --tta or None; source of the photo numbers)
POINTS = (
    ("1: 40 ep. at 320", "v2/eval/gda-yolo11n-results.json", 0.402, None),  # docs/real-photo-check.md
    ("2: 60 ep. at 320", "v2-continued/eval/gda-yolo11n-results.json", 0.439, None),  # same
    ("3: + 4 at 480", "v2-480/eval/gda-yolo11n-results.json", 0.394, None),  # same
    ("4: + close range (committed)", "v2-close/eval/gda-yolo11n-results.json", 0.455, 0.508),  # v2-close/photo-check*
    ("5: + far views", "v2-far/eval/gda-yolo11n-results.json", 0.409, None),  # docs/real-photo-check.md
    ("6: + 6 epochs", "v2-long/eval/gda-yolo11n-results.json", 0.402, 0.455),  # v2-long/photo-check*
    ("7: sunlit only, e1", "v2-sunlit/eval/gda-yolo11n-results.json", 0.492, 0.538),  # v2-sunlit/photo-check*
    ("7: sunlit only, e3", "v2-sunlit/eval/gda-yolo11n-last-results.json", 0.538, 0.591),  # same
    ("8: sunlit + plain, e2", "v2-mixed/eval/gda-yolo11n-results.json", 0.470, 0.545),  # v2-mixed/photo-check*
    ("8: sunlit + plain, e3", "v2-mixed/eval/gda-yolo11n-last-results.json", 0.492, 0.568),  # same
    ("10: ripe-sunlit + plain, e2", "v2-ripe/eval/gda-yolo11n-results.json", 0.500, 0.561),  # v2-ripe/photo-check*
)
GOAL_TEST, GOAL_PHOTOS = 0.85, 0.6


def test_map50(path: Path) -> float:
    results = json.loads(path.read_text())["results"]
    return next(r["mask"]["map50"] for r in results if r["model"] == "gda-yolo11n" and r["dataset"] == "test")


def main() -> None:
    fig, ax = plt.subplots(figsize=(8, 5.5))
    for label, rel, one_view, tta in POINTS:
        x = test_map50(REPO / "lab/training" / rel)
        colour = "tab:orange" if label.split(":")[0] in ("7", "8", "10") else "tab:blue"
        ax.plot(x, one_view, "o", color=colour)
        left = label == "7: sunlit only, e3"  # beside phase 7's epoch 1, which has the same test score
        ax.annotate(
            label,
            (x, one_view),
            textcoords="offset points",
            xytext=(-6 if left else 6, -3),
            fontsize=7,
            ha="right" if left else "left",
        )
        if tta is not None:
            ax.plot(x, tta, "o", mfc="none", color=colour)
            ax.plot([x, x], [one_view, tta], ":", color=colour, lw=0.8)
    lo_x, hi_x = ax.get_xlim()
    lo_y, hi_y = ax.get_ylim()
    hi_x, hi_y = max(hi_x, GOAL_TEST + 0.01), max(hi_y, GOAL_PHOTOS + 0.02)
    ax.fill_between([GOAL_TEST, hi_x], GOAL_PHOTOS, hi_y, color="tab:green", alpha=0.15, label="the issue's goal")
    ax.axvline(GOAL_TEST, color="tab:green", ls="--", lw=0.8)
    ax.axhline(GOAL_PHOTOS, color="tab:green", ls="--", lw=0.8)
    ax.set_xlim(lo_x, hi_x)
    ax.set_ylim(lo_y, hi_y)
    ax.plot([], [], "o", color="grey", label="one view")
    ax.plot([], [], "o", mfc="none", color="grey", label="--tta (six views fused)")
    ax.plot([], [], "o", color="tab:orange", label="trained with sunlit leaves")
    ax.set_xlabel("dataset v2 test set, amodal mask mAP@50 (100 renders, 654 fruits)")
    ax.set_ylabel("real photos, best box recall at precision >= 0.5 (132 fruits)")
    ax.set_title("GDA-YOLO11n, models v2 phases: the renders against the photos")
    ax.legend(fontsize=7, loc="upper left")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out = REPO / "docs/phases-renders-vs-photos.png"
    fig.savefig(out, dpi=120)
    print(f"wrote {out.relative_to(REPO)}")


if __name__ == "__main__":
    main()
