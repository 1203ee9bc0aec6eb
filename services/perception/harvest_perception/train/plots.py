"""Comparison plots of several models: amodal-mask PR curves per dataset."""

from __future__ import annotations

from pathlib import Path

from harvest_perception.train.evaluate import EvalResult

__all__ = ["plot_pr_curves"]


def plot_pr_curves(results: list[EvalResult], path: Path) -> Path:
    """One panel per dataset (test, then each occlusion subset), one PR curve per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    datasets = list(dict.fromkeys(r.dataset for r in results))
    fig, axes = plt.subplots(1, len(datasets), figsize=(3.2 * len(datasets), 3.4), squeeze=False, sharey=True)
    for ax, dataset in zip(axes[0], datasets, strict=True):
        rows = [r for r in results if r.dataset == dataset]
        for r in rows:
            recall = np.linspace(0.0, 1.0, len(r.mask_pr_curve))
            ax.plot(recall, r.mask_pr_curve, label=f"{r.model} ({r.mask.map50:.3f})")
        ax.set(title=f"{dataset} ({rows[0].images} img)", xlabel="Recall", xlim=(0, 1), ylim=(0, 1.02))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower left", title="mAP@50", title_fontsize=7)
    axes[0][0].set_ylabel("Precision (amodal mask, IoU 0.5)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
