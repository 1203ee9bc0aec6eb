"""The synthetic amodal citrus dataset: the paper's split (700/200/100 at 640x480) in the Ultralytics YOLO-seg
layout with AMODAL polygons, COCO files with amodal + visible masks and occlusion ratios, and the
occlusion-sensitive subsets (256x256 crops from held-out renders, grouped by class, tripled with the paper's
augmentations).

Resumable and idempotent: each image is written image -> label -> sidecar JSON (atomically, last), and a
view is a pure function of (seed, split, tree, view), so an interrupted run continues where it stopped and
produces the same bytes. ``READY`` is written only when everything, COCO files included, is complete.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np

from harvest_core.rules import NON_NEGATIVE, OneOf, Range, check_fields
from harvest_sim import __version__
from harvest_sim.annotations import COCO_CATEGORY, Instance, LabelPolicy, coco_annotation, mask_polygon, yolo_line
from harvest_sim.augment import PaperAugmentation
from harvest_sim.camera import Intrinsics, clip_polygon_to_rect
from harvest_sim.occlusion import OcclusionLevel, occlusion_level
from harvest_sim.validation import require
from harvest_sim.views import RenderedView, ViewRandomisation, ViewScene

log = logging.getLogger(__name__)

# Bumped whenever the same seed would render different bytes. 1: first release; 2: occluder-leaf pool
# placements, fixed weld anchor, hand-camera roll; 3: upright eye-in-hand camera, no rolled views by default;
# 4: domain randomisation (harvest_sim.domain), subset crops on a frame-sized canvas (training fruit scale).
DATASET_FORMAT = 4
GENERATOR_VERSION = f"harvest-sim-dataset/{DATASET_FORMAT} (harvest-sim {__version__})"
_SPLIT_CODES = {"train": 1, "val": 2, "test": 3, "occlusion": 4}


@dataclass(frozen=True)
class DatasetConfig:
    out_dir: Path = field(metadata={"help": "output folder (default data/citrus-amodal-v2)"})
    seed: Annotated[int, NON_NEGATIVE] = field(default=0, metadata={"help": "master seed (same seed, same bytes)"})
    n_train: Annotated[int, NON_NEGATIVE] = field(default=700, metadata={"help": "train images (paper: 700)"})
    n_val: Annotated[int, NON_NEGATIVE] = field(default=200, metadata={"help": "val images (paper: 200)"})
    n_test: Annotated[int, NON_NEGATIVE] = field(default=100, metadata={"help": "test images (paper: 100)"})
    width: int = 640
    height: int = 480
    hfov_deg: float = field(default=65.0, metadata={"help": "horizontal field of view (D415-like)"})
    views_per_tree: Annotated[int, Range(ge=1, le=1000)] = field(
        default=10, metadata={"help": "views rendered per random tree"}
    )
    subset_crops_per_class: Annotated[int, Range(ge=0, le=100000)] = field(
        default=20, metadata={"help": "base crops per occlusion class (each tripled by augmentation)"}
    )
    subset_copies: Annotated[int, Range(ge=1, le=100)] = field(
        default=3, metadata={"help": "the crop itself + (copies - 1) augmented versions"}
    )
    crop_size: int = 256
    # Subset crops are pasted, at their native scale, on a grey square canvas this large (0: the frame's long
    # side), so that a model whose input is the frame's size sees their fruits at the scale it was trained
    # on; the first subsets were upscaled 256 -> 320 instead, 2.5x the training scale. crop_size = no canvas.
    subset_canvas_px: int = field(
        default=0,
        metadata={
            "help": "grey square canvas the subset crops are pasted on, unscaled (0: the frame's long side, so "
            "their fruits keep the training scale at the model input; the crop size: no canvas)"
        },
    )
    # The harvest camera's pre-grasp view has the target fruit large and in the middle (median 131 px wide at
    # 640x480, ~0.28 m away); dataset v2's views rarely do, at high occlusion almost never. A close-range set
    # (docs/sim.md) forces an occlusion class on each view's centre fruit with these weights.
    centre_level_weights: tuple[float, float, float, float] = field(
        default=(0.0, 0.0, 0.0, 0.0),
        metadata={
            "help": "weights (zero, low, medium, high) of an occlusion class forced on the fruit nearest each "
            "view's image centre; all 0 (default, dataset v2): none"
        },
    )
    image_format: Annotated[str, OneOf(("jpg", "png"))] = field(
        default="jpg", metadata={"help": "image file format: jpg or png"}
    )
    jpeg_quality: Annotated[int, Range(ge=50, le=100)] = 95
    labels: LabelPolicy = field(default_factory=LabelPolicy)
    randomisation: ViewRandomisation = field(default_factory=ViewRandomisation)
    augmentation: PaperAugmentation = field(default_factory=PaperAugmentation)

    def __post_init__(self) -> None:
        object.__setattr__(self, "out_dir", Path(self.out_dir))
        check_fields(self, "dataset.")  # the declared ranges
        w = self.centre_level_weights
        require(
            len(w) == 4 and all(math.isfinite(x) and x >= 0 for x in w),
            "dataset.centre_level_weights",
            f"must be 4 finite weights >= 0 (zero, low, medium, high), got {tuple(w)}",
        )
        require(
            16 <= self.crop_size <= min(self.width, self.height),
            "dataset.crop_size",
            f"must be in [16, {min(self.width, self.height)}], got {self.crop_size}",
        )
        require(
            self.subset_canvas_px == 0 or self.crop_size <= self.subset_canvas_px <= 4096,
            "dataset.subset_canvas_px",
            f"must be 0 (the frame's long side) or in [crop_size, 4096], got {self.subset_canvas_px}",
        )

    @property
    def canvas_px(self) -> int:
        return self.subset_canvas_px or max(self.width, self.height)

    @property
    def splits(self) -> dict[str, int]:
        return {"train": self.n_train, "val": self.n_val, "test": self.n_test}

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_hfov(self.width, self.height, self.hfov_deg)


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng(list(key))


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def _encode_image(rgb: np.ndarray, fmt: str, quality: int) -> bytes:
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if fmt == "jpg" else [cv2.IMWRITE_PNG_COMPRESSION, 3]
    ok, buf = cv2.imencode(f".{fmt}", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), params)
    if not ok:
        raise RuntimeError("image encoding failed")
    return buf.tobytes()


def view_instances(view: RenderedView, policy: LabelPolicy) -> list[Instance]:
    out = []
    for f in view.fruits:
        if f.amodal is None or f.visible is None or not policy.accepts(f.amodal_px, f.visible_px):
            continue
        out.append(
            Instance(
                fruit_id=f.index,
                polygon_px=f.amodal.polygon_px,
                amodal=f.amodal.mask,
                visible=f.visible,
                depth_m=f.depth_m,
            )
        )
    return out


class _SampleWriter:
    """Writes image + YOLO label + sidecar (COCO fields of one image) for one folder layout."""

    def __init__(self, root: Path, images: Path, labels: Path, work: Path, cfg: DatasetConfig) -> None:
        self.root, self.images, self.labels, self.work, self.cfg = root, images, labels, work, cfg
        for d in (images, labels, work):
            d.mkdir(parents=True, exist_ok=True)

    def done(self, stem: str) -> bool:
        return (self.work / f"{stem}.json").exists()

    def write(self, stem: str, rgb: np.ndarray, instances: list[Instance], extra: dict) -> None:
        h, w = rgb.shape[:2]
        name = f"{stem}.{self.cfg.image_format}"
        _write_atomic(self.images / name, _encode_image(rgb, self.cfg.image_format, self.cfg.jpeg_quality))
        lines = [yolo_line(i.polygon_px, w, h) for i in instances if len(i.polygon_px) >= 3]
        _write_atomic(self.labels / f"{stem}.txt", ("\n".join(lines) + ("\n" if lines else "")).encode())
        sidecar = {
            "file_name": str((self.images / name).relative_to(self.root)),
            "width": w,
            "height": h,
            **extra,
            "annotations": [coco_annotation(i, self.cfg.labels.zero_tolerance) for i in instances],
        }
        _write_atomic(self.work / f"{stem}.json", json.dumps(sidecar).encode())

    def coco(self, description: str) -> dict:
        images: list[dict] = []
        annotations: list[dict] = []
        for img_id, path in enumerate(sorted(self.work.glob("*.json")), start=1):
            side = json.loads(path.read_text())
            anns = side.pop("annotations")
            images.append({"id": img_id, **side})
            for a in anns:
                annotations.append({"id": len(annotations) + 1, "image_id": img_id, **a})
        return {
            "info": {"description": description, "version": GENERATOR_VERSION},
            "images": images,
            "annotations": annotations,
            "categories": [COCO_CATEGORY],
        }


class DatasetVersionError(RuntimeError):
    """The output folder holds a partial or complete dataset of another generator version or config."""


class DatasetGenerator:
    """Generates the dataset described in the module docstring; see ``run``."""

    def __init__(self, cfg: DatasetConfig, progress: bool = True) -> None:
        self.cfg = cfg
        self.progress = progress
        self.root = cfg.out_dir.resolve()

    # --- main split -----------------------------------------------------------------------------------
    def _progress(self, total: int, desc: str, initial: int = 0):
        from tqdm import tqdm

        return tqdm(
            total=total,
            desc=desc,
            initial=initial,
            disable=not self.progress,
            unit="img",
            dynamic_ncols=True,
            mininterval=2.0,
        )

    def generate_split(self, split: str, n: int) -> None:
        cfg = self.cfg
        writer = _SampleWriter(
            self.root, self.root / "images" / split, self.root / "labels" / split, self.root / ".work" / split, cfg
        )
        stems = [(i // cfg.views_per_tree, i % cfg.views_per_tree) for i in range(n)]
        name = lambda t, v: f"{split}_{t:04d}_{v:02d}"  # noqa: E731
        done = sum(writer.done(name(t, v)) for t, v in stems)
        code = _SPLIT_CODES[split]
        with self._progress(n, split, done) as bar:
            for tree in range(math.ceil(n / cfg.views_per_tree)):
                todo = [v for t, v in stems if t == tree and not writer.done(name(t, v))]
                if not todo:
                    continue
                scene = ViewScene.random(_rng(cfg.seed, code, tree), cfg.intrinsics, cfg.randomisation)
                try:
                    for v in todo:
                        view = scene.render_view(_rng(cfg.seed, code, tree, v, 1), self._centre_level(code, tree, v))
                        writer.write(
                            name(tree, v),
                            view.rgb,
                            view_instances(view, cfg.labels),
                            {"tree": tree, "view": v, "t_world_camera": np.round(view.t_world_camera, 6).tolist()},
                        )
                        bar.update(1)
                finally:
                    scene.close()
        coco = writer.coco(f"citrus-amodal {split}")
        _write_atomic(self.root / f"annotations_{split}.json", json.dumps(coco).encode())

    def _centre_level(self, code: int, tree: int, view: int) -> OcclusionLevel | None:
        """The class forced on a view's centre fruit, from its own stream (the view's stream stays as in v2)."""
        w = np.asarray(self.cfg.centre_level_weights, dtype=float)
        if w.sum() <= 0:
            return None
        return list(OcclusionLevel)[int(_rng(self.cfg.seed, code, tree, view, 3).choice(4, p=w / w.sum()))]

    # --- occlusion-sensitive subsets --------------------------------------------------------------------
    def _crop(
        self, view: RenderedView, fruit_index: int, rng: np.random.Generator, level: OcclusionLevel
    ) -> tuple[np.ndarray, list[Instance]] | None:
        cfg = self.cfg
        s = cfg.crop_size
        h, w = view.rgb.shape[:2]
        f = view.fruits[fruit_index]
        assert f.amodal is not None, "a crop is centred on a fruit in view"
        u0, v0, u1, v1 = f.amodal.bbox
        if u1 - u0 > s - 16 or v1 - v0 > s - 16 or u1 - u0 < 40 or u0 < 0 or v0 < 0 or u1 > w - 1 or v1 > h - 1:
            return None
        # Random window containing the whole fruit, inside the image.
        x_lo, x_hi = max(0, int(math.ceil(u1)) + 8 - s), min(w - s, int(math.floor(u0)) - 8)
        y_lo, y_hi = max(0, int(math.ceil(v1)) + 8 - s), min(h - s, int(math.floor(v0)) - 8)
        if x_lo > x_hi or y_lo > y_hi:
            return None
        x0, y0 = int(rng.integers(x_lo, x_hi + 1)), int(rng.integers(y_lo, y_hi + 1))
        instances = []
        for g in view.fruits:
            if g.amodal is None or g.visible is None:  # measured together
                continue
            amodal = g.amodal.mask[y0 : y0 + s, x0 : x0 + s]
            visible = g.visible[y0 : y0 + s, x0 : x0 + s]
            a_px, v_px = int(np.count_nonzero(amodal)), int(np.count_nonzero(visible))
            if not cfg.labels.accepts(a_px, v_px):
                continue
            poly = clip_polygon_to_rect(g.amodal.polygon_px - [x0, y0], 0.0, 0.0, float(s), float(s))
            inst = Instance(
                fruit_id=g.index, polygon_px=poly, amodal=amodal.copy(), visible=visible.copy(), depth_m=g.depth_m
            )
            # Every labelled fruit in a crop must belong to the subset's class, so per-class metrics
            # measure that class only.
            if occlusion_level(inst.occlusion_ratio, cfg.labels.zero_tolerance) != level:
                return None
            instances.append(inst)
        return view.rgb[y0 : y0 + s, x0 : x0 + s].copy(), instances

    def generate_subsets(self) -> dict[str, int]:
        cfg = self.cfg
        base = self.root / "occlusion"
        levels = list(OcclusionLevel)
        if all((base / lv.label / "annotations.json").exists() for lv in levels):
            return {lv.label: len(list((base / lv.label / "images").glob("*"))) for lv in levels}
        # Small enough to regenerate whole: a partial subset from an interrupted run is discarded.
        shutil.rmtree(base, ignore_errors=True)
        writers = {
            lv: _SampleWriter(
                base / lv.label,
                base / lv.label / "images",
                base / lv.label / "labels",
                self.root / ".work" / "occlusion" / lv.label,
                cfg,
            )
            for lv in levels
        }
        for wtr in writers.values():
            shutil.rmtree(wtr.work, ignore_errors=True)
            wtr.work.mkdir(parents=True)
        counts = {lv: 0 for lv in levels}
        target = cfg.subset_crops_per_class
        code = _SPLIT_CODES["occlusion"]
        max_views = max(40, target * len(levels) * 8)
        scene = None
        with self._progress(target * len(levels) * cfg.subset_copies, "occlusion subsets") as bar:
            for i in range(max_views):
                needy = [lv for lv in levels if counts[lv] < target]
                if not needy:
                    break
                tree, v = divmod(i, cfg.views_per_tree)
                if v == 0 or scene is None:
                    if scene is not None:
                        scene.close()
                    scene = ViewScene.random(_rng(cfg.seed, code, tree), cfg.intrinsics, cfg.randomisation)
                level = needy[i % len(needy)]
                rng = _rng(cfg.seed, code, tree, v, 2)
                view = scene.render_view(rng, forced_level=level)
                order = [f.index for f in view.fruits if f.amodal is not None and f.visible_px > 0]
                rng.shuffle(order)
                taken = 0
                for idx in order:
                    f = view.fruits[idx]
                    lv = occlusion_level(f.ratio, cfg.labels.zero_tolerance)
                    if counts[lv] >= target or not cfg.labels.accepts(f.amodal_px, f.visible_px):
                        continue
                    crop = self._crop(view, idx, rng, lv)
                    if crop is None:
                        continue
                    self._write_crop_copies(writers[lv], f"{lv.label}_{counts[lv]:04d}", crop, rng)
                    counts[lv] += 1
                    bar.update(cfg.subset_copies)
                    taken += 1
                    if taken >= 2:
                        break
        if scene is not None:
            scene.close()
        short = {lv.label: counts[lv] for lv in levels if counts[lv] < target}
        if short:
            log.warning("occlusion subsets short of crops after %d views: %s", max_views, short)
        for lv, wtr in writers.items():
            _write_yolo_yaml(base / lv.label, {"train": "images", "val": "images", "test": "images"})
            coco = wtr.coco(f"citrus-amodal occlusion subset {lv.label}")
            _write_atomic(base / lv.label / "annotations.json", json.dumps(coco).encode())
        return {lv.label: counts[lv] * cfg.subset_copies for lv in levels}

    def _write_crop_copies(
        self, writer: _SampleWriter, stem: str, crop: tuple[np.ndarray, list[Instance]], rng: np.random.Generator
    ) -> None:
        rgb, instances = crop
        writer.write(f"{stem}_a0", *self._on_canvas(rgb, instances), {"augmented": False})
        for k in range(1, self.cfg.subset_copies):
            masks = [m for inst in instances for m in (inst.amodal, inst.visible)]
            aug_rgb, warped = self.cfg.augmentation.apply(rng, rgb, masks)
            aug = []
            for j, inst in enumerate(instances):
                amodal, visible = warped[2 * j], warped[2 * j + 1] & warped[2 * j]
                if not np.any(amodal):
                    continue
                aug.append(
                    Instance(
                        fruit_id=inst.fruit_id,
                        polygon_px=mask_polygon(amodal),
                        amodal=amodal,
                        visible=visible,
                        depth_m=inst.depth_m,
                    )
                )
            writer.write(f"{stem}_a{k}", *self._on_canvas(aug_rgb, aug), {"augmented": True})

    def _on_canvas(self, rgb: np.ndarray, instances: list[Instance]) -> tuple[np.ndarray, list[Instance]]:
        """Paste a crop, unscaled, in the centre of a grey canvas (Ultralytics' letterbox grey, 114)."""
        n = self.cfg.canvas_px
        h, w = rgb.shape[:2]
        if n <= max(h, w):
            return rgb, instances
        y0, x0 = (n - h) // 2, (n - w) // 2
        canvas = np.full((n, n, 3), 114, np.uint8)
        canvas[y0 : y0 + h, x0 : x0 + w] = rgb

        def pad(mask: np.ndarray) -> np.ndarray:
            out = np.zeros((n, n), mask.dtype)
            out[y0 : y0 + h, x0 : x0 + w] = mask
            return out

        moved = [
            Instance(
                fruit_id=inst.fruit_id,
                polygon_px=np.asarray(inst.polygon_px, float) + [x0, y0],
                amodal=pad(inst.amodal),
                visible=pad(inst.visible),
                depth_m=inst.depth_m,
            )
            for inst in instances
        ]
        return canvas, moved

    # --- bookkeeping -------------------------------------------------------------------------------------
    def run(self) -> dict:
        """Generate everything missing, then write data.yaml, the contact sheet and READY."""
        cfg = self.cfg
        self.root.mkdir(parents=True, exist_ok=True)
        self._check_resume_compatible()
        ready = self.root / "READY"
        if ready.exists():
            ready.unlink()  # regenerate/verify: READY must only ever describe a complete dataset
        for split, n in cfg.splits.items():
            self.generate_split(split, n)
        subsets = self.generate_subsets()
        _write_yolo_yaml(self.root, {"train": "images/train", "val": "images/val", "test": "images/test"})
        from harvest_sim.contact_sheet import contact_sheet

        sheet_split = next((s for s in ("val", "train", "test") if cfg.splits[s] > 0), None)
        if sheet_split is not None:
            contact_sheet(self.root, sheet_split, self.root / "contact_sheet.png")
        info = {
            "generator_version": GENERATOR_VERSION,
            "seed": cfg.seed,
            "config": _jsonable(asdict(cfg)),
            "counts": self.counts(),
            "subsets": subsets,
            "sha256": dataset_sha256(self.root),
        }
        _write_atomic(ready, json.dumps(info, indent=2).encode())
        return info

    def _check_resume_compatible(self) -> None:
        """Resuming is only sound with the same generator and config: otherwise images would mix."""
        stamp = {"generator_version": GENERATOR_VERSION, "config": _jsonable(asdict(self.cfg))}
        stamp["config"].pop("out_dir")
        path = self.root / ".work" / "generator.json"
        if path.exists():
            old = json.loads(path.read_text())
            if old != stamp:
                raise DatasetVersionError(
                    f"{self.root} was started by {old.get('generator_version')} with another config; "
                    "write to a new folder (or delete this one) instead of mixing datasets"
                )
            return
        if (self.root / "images").exists():
            raise DatasetVersionError(f"{self.root} holds images of an unknown generator; use a new folder")
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_atomic(path, json.dumps(stamp, indent=2).encode())

    def counts(self) -> dict:
        out = {}
        for split in self.cfg.splits:
            coco = json.loads((self.root / f"annotations_{split}.json").read_text())
            per_level = {lv.label: 0 for lv in OcclusionLevel}
            for a in coco["annotations"]:
                per_level[a["occlusion_level"]] += 1
            out[split] = {
                "images": len(coco["images"]),
                "instances": len(coco["annotations"]),
                "instances_per_occlusion_level": per_level,
            }
        return out


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted(_jsonable(v) for v in obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _write_yolo_yaml(root: Path, splits: dict[str, str]) -> None:
    import yaml

    doc = {"path": str(root.resolve()), **splits, "names": {0: "citrus"}}
    _write_atomic(root / "data.yaml", yaml.safe_dump(doc, sort_keys=False).encode())


def dataset_sha256(root: Path) -> str:
    """sha256 over (relative path, bytes) of every image and label file, in sorted path order.

    Only ``.jpg/.png/.txt`` under ``images/`` and ``labels/`` count: trainers drop caches there (Ultralytics
    writes ``labels/train.cache``), which must not change the dataset's identity."""
    h = hashlib.sha256()
    root = Path(root)
    files = []
    for p in root.rglob("*"):
        rel = p.relative_to(root)
        if (
            p.suffix in (".jpg", ".png", ".txt")
            and p.is_file()
            and ".work" not in rel.parts
            and ("images" in rel.parts or "labels" in rel.parts)
        ):
            files.append(rel)
    for rel in sorted(files):
        h.update(str(rel).encode())
        h.update(b"\0")
        h.update((root / rel).read_bytes())
    return h.hexdigest()
