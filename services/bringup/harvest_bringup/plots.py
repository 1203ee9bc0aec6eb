"""A bar chart of harvest success per occlusion level (the picture of Table III)."""

from __future__ import annotations

from pathlib import Path


def plot_results(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    levels = [r for r in rows if r["level"] != "all"]
    fig, ax = plt.subplots(figsize=(5, 3.2))
    bars = ax.bar([r["level"] for r in levels], [100 * r["H"] for r in levels], color="#e8891c")
    for bar, r in zip(bars, levels, strict=True):
        ax.annotate(
            f"{r['n_picked']}/{r['n_total']}",
            (bar.get_x() + bar.get_width() / 2, bar.get_height()),
            ha="center",
            va="bottom",
            fontsize=9,
        )
    ax.set_ylim(0, 110)
    ax.set_ylabel("harvest success H (%)")
    ax.set_xlabel("occlusion level")
    ax.set_title("Closed-loop harvesting in simulation")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
