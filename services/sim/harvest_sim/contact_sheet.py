"""A contact sheet of dataset images with amodal (yellow) and visible (cyan) outlines and each fruit's
occlusion ratio, so a person can check the labels at a glance."""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np
from pycocotools import mask as mask_utils

log = logging.getLogger(__name__)

AMODAL_BGR = (0, 230, 255)
VISIBLE_BGR = (255, 220, 0)


def draw_annotations(bgr: np.ndarray, annotations: list[dict]) -> np.ndarray:
    out = bgr.copy()
    for a in annotations:
        poly = np.array(a["amodal_polygon"], dtype=float).reshape(-1, 2) - 0.5
        cv2.polylines(out, [np.round(poly * 4).astype(np.int32)], True, AMODAL_BGR, 1, cv2.LINE_AA, shift=2)
        vis = mask_utils.decode(a["visible_segmentation"])
        contours, _ = cv2.findContours(vis, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(out, contours, -1, VISIBLE_BGR, 1, cv2.LINE_AA)
        x, y, w, _ = a["bbox"]
        cv2.putText(
            out,
            f"{100 * a['occlusion_ratio']:.0f}%",
            (int(x + w / 2) - 12, max(int(y) - 3, 10)),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
    return out


def contact_sheet(
    root: Path,
    split: str,
    out_path: Path,
    n_images: int = 12,
    columns: int = 4,
    scale: float = 0.5,
    annotations_file: Path | None = None,
) -> Path:
    """Draw the first ``n_images`` of a split (or any COCO file of this dataset) into one PNG."""
    root = Path(root)
    coco = json.loads((annotations_file or root / f"annotations_{split}.json").read_text())
    by_image: dict[int, list[dict]] = {}
    for a in coco["annotations"]:
        by_image.setdefault(a["image_id"], []).append(a)
    tiles = []
    base = annotations_file.parent if annotations_file else root
    for img in coco["images"][:n_images]:
        bgr = cv2.imread(str(base / img["file_name"]))
        if bgr is None:
            raise FileNotFoundError(base / img["file_name"])
        tile = draw_annotations(bgr, by_image.get(img["id"], []))
        tiles.append(cv2.resize(tile, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA))
    if not tiles:
        raise ValueError(f"no images in {split}")
    h, w = tiles[0].shape[:2]
    rows = (len(tiles) + columns - 1) // columns
    sheet = np.zeros((rows * h, columns * w, 3), dtype=np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, columns)
        sheet[r * h : r * h + t.shape[0], c * w : c * w + t.shape[1]] = t
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_path), sheet)
    log.info("contact sheet written to %s", out_path)
    return out_path


def domain_contact_sheet(out_path: Path, seed: int = 3, n_views: int = 2, scale: float = 0.35) -> Path:
    """Each domain-randomisation factor alone on the same views: none, every factor, all (docs/).

    The probabilistic factors (backlight, flare) are forced on so that their tile shows them.
    """
    from dataclasses import replace

    from harvest_sim.camera import Intrinsics
    from harvest_sim.domain import FACTORS, DomainRandomisation, parse_factors
    from harvest_sim.views import ViewRandomisation, ViewScene

    rnd = ViewRandomisation()
    intr = Intrinsics.from_hfov(640, 480, 65.0)
    columns = ["none", *FACTORS, "all"]
    tiles = []
    scene = ViewScene.random(np.random.default_rng([seed, 0]), intr, rnd)
    try:
        for v in range(n_views):
            for name in columns:
                factors = {"none": "none", "all": "all"}.get(name, name)
                scene.rnd = replace(
                    rnd,
                    domain=DomainRandomisation(
                        factors=parse_factors(factors), backlight_probability=1.0, flare_probability=1.0
                    ),
                )
                view = scene.render_view(np.random.default_rng([seed, 1, v]))
                tile = cv2.resize(view.rgb[..., ::-1], None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                cv2.rectangle(tile, (0, 0), (tile.shape[1], 16), (0, 0, 0), -1)
                cv2.putText(tile, name, (4, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
                tiles.append(tile)
            per_row = (len(columns) + 1) // 2  # two rows per view
            while len(tiles) % per_row:  # each view starts a row
                tiles.append(np.zeros_like(tiles[-1]))
    finally:
        scene.close()
    h, w = tiles[0].shape[:2]
    rows = (len(tiles) + per_row - 1) // per_row
    sheet = np.zeros((rows * h, per_row * w, 3), dtype=np.uint8)
    for k, t in enumerate(tiles):
        r, c = divmod(k, per_row)
        sheet[r * h : (r + 1) * h, c * w : (c + 1) * w] = t
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out_path), sheet)
    log.info("domain-randomisation sheet written to %s", out_path)
    return out_path
