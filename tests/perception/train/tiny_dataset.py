"""A tiny YOLO-seg dataset of cv2-drawn "fruit" ellipses with polygon labels, for tests."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def _write_split(root: Path, split: str, count: int, size: int, rng: np.random.Generator) -> None:
    images, labels = root / "images" / split, root / "labels" / split
    images.mkdir(parents=True, exist_ok=True)
    labels.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        img = np.full((size, size, 3), (40, 110, 40), np.uint8)  # leafy green
        rows = []
        for _ in range(int(rng.integers(1, 4))):
            cx, cy = (int(v) for v in rng.integers(size // 5, 4 * size // 5, 2))
            ax, ay = (int(v) for v in rng.integers(size // 10, size // 5, 2))
            poly = cv2.ellipse2Poly((cx, cy), (ax, ay), 0, 0, 360, 20)
            cv2.fillPoly(img, [poly], (0, 140, 250))  # orange
            xy = np.clip(poly.astype(np.float64) / size, 0, 1).reshape(-1)
            rows.append("0 " + " ".join(f"{v:.5f}" for v in xy))
        cv2.imwrite(str(images / f"{i:03d}.png"), img)
        (labels / f"{i:03d}.txt").write_text("\n".join(rows) + "\n")


def make_tiny_dataset(root: Path, size: int = 64, train: int = 8, val: int = 2, seed: int = 0) -> Path:
    """Write the dataset under ``root``; return its data.yaml."""
    rng = np.random.default_rng(seed)
    _write_split(root, "train", train, size, rng)
    _write_split(root, "val", val, size, rng)
    _write_split(root, "test", val, size, rng)
    data = root / "data.yaml"
    data.write_text(f"path: {root}\ntrain: images/train\nval: images/val\ntest: images/test\nnames:\n  0: citrus\n")
    return data
