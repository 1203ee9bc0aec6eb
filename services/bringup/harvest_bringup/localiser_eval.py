"""``harvest eval-localiser``: 3D error of both depth strategies against simulator ground truth.

For each seed a :class:`harvest_sim.scene.HarvestScene` is built with fruits at the four occlusion levels
(zero, low, medium, high, requested for fruits 0-3 in the home camera view; any further fruit keeps its
natural occlusion). One RGB-D frame is rendered (D415-like depth noise and holes), the camera pose comes from
our own chain — pinocchio FK of the sim's joint state, then the hand-eye transform from config — and every
fruit in view is localised from

* its ground-truth amodal mask, and
* the matching instance of a segmentation model (``--model``; IoU >= 0.5 with the ground-truth amodal mask,
  one-to-one greedy by IoU), when a model is given: fruits the model misses are counted per level.

Errors are measured in the base frame against the true fruit centre and against the true front surface (the
point of the fruit's ellipsoid nearest the camera on the ray through its centre). Instances are binned by the
*measured* ground-truth occlusion ratio (the sim's classes: zero <= 1 %, low <= 20 %, medium <= 50 %, high).
Heavy imports (MuJoCo, the sim, onnxruntime, matplotlib) happen inside the functions.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from harvest_core.camera import PinholeCamera
from harvest_core.masks import bounding_box, greedy_pairs, iou_matrix
from harvest_core.occlusion import LEVEL_NAMES, occlusion_level
from harvest_core.transforms import matrix_from_quat_xyzw
from harvest_localiser.config import STRATEGIES, LocalisationConfig
from harvest_localiser.depth import MaskCrop
from harvest_localiser.errors import Rejected
from harvest_localiser.kinematics import HandKinematics
from harvest_localiser.localise import localise_instance

from .localiser_eval_config import EvalConfig

log = logging.getLogger(__name__)

LEVELS = LEVEL_NAMES
SOURCES = ("ground_truth", "model")


@dataclass
class Record:
    seed: int
    fruit: int
    level: str
    occlusion_ratio: float
    source: str  # ground_truth | model
    strategy: str  # paper | robust
    status: str  # ok | <reject reason> | missed
    err_centre_mm: float = math.nan  # the strategy's centre estimate (PickingTarget.centre_base_m) vs the true centre
    err_front_mm: float = math.nan  # its front-surface picking point (PickingTarget.point_base_m) vs the true front
    mask_iou: float = math.nan
    occlusion_estimate: float = math.nan


@dataclass
class EvalResult:
    config: EvalConfig
    records: list[Record] = field(default_factory=list)
    model_id: str = ""

    def to_json(self) -> str:
        return json.dumps(
            {"config": asdict(self.config), "model_id": self.model_id, "records": [asdict(r) for r in self.records]},
            indent=1,
        )


def level_of(ratio: float) -> str:
    """The occlusion level of a measured ratio, as its name (harvest_core.occlusion)."""
    return occlusion_level(ratio).label


def front_surface(centre: np.ndarray, quat_xyzw: np.ndarray, radii: np.ndarray, eye: np.ndarray) -> np.ndarray:
    """Point of the ellipsoid nearest ``eye`` on the segment from ``eye`` to its centre (all base frame)."""
    r = matrix_from_quat_xyzw(quat_xyzw)
    a = r @ np.diag(1.0 / np.asarray(radii) ** 2) @ r.T
    d = centre - eye
    d = d / np.linalg.norm(d)
    return centre - d / math.sqrt(d @ a @ d)


def mask_crop_of(mask: np.ndarray) -> MaskCrop:
    box = bounding_box(mask)
    if box is None:
        raise ValueError("empty mask")
    x0, y0, w, h = box
    return MaskCrop(mask[y0 : y0 + h, x0 : x0 + w], x0, y0, mask.shape[1], mask.shape[0])


def match_instances(pred: list[np.ndarray], truth: list[np.ndarray], min_iou: float) -> dict[int, tuple[int, float]]:
    """One-to-one by descending amodal-mask IoU (harvest_core.masks.greedy_pairs): truth index ->
    (prediction index, IoU), pairs with IoU >= ``min_iou`` only."""
    return {t: (p, iou) for t, p, iou in greedy_pairs(iou_matrix(truth, pred), min_iou)}


def _localise(
    mask: np.ndarray,
    score: float,
    depth: np.ndarray,
    cam: PinholeCamera,
    t_base_camera: np.ndarray,
    cfg: LocalisationConfig,
    strategy: str,
    base: Record,
    centre: np.ndarray,
    front: np.ndarray,
) -> Record:
    rec = Record(**{**asdict(base), "strategy": strategy})
    try:
        t = localise_instance(mask_crop_of(mask), depth, cam, t_base_camera, cfg, score=score, strategy=strategy)
    except Rejected as exc:
        rec.status = exc.reason
        return rec
    rec.status = "ok"
    rec.err_centre_mm = float(np.linalg.norm(t.centre_base - centre) * 1e3)
    rec.err_front_mm = float(np.linalg.norm(t.front_base - front) * 1e3)
    rec.occlusion_estimate = t.occlusion_estimate
    return rec


def evaluate_scene(
    seed: int, cfg: EvalConfig, loc: LocalisationConfig, kin: HandKinematics, segmenter=None, sizer=None
) -> list[Record]:
    from harvest_sim.scene import HarvestScene

    records: list[Record] = []
    with HarvestScene.from_seed(seed, occlusion_levels=LEVELS) as scene:
        rgb, depth, intr = scene.render_rgbd()
        gt = scene.ground_truth()
        q = scene.joint_positions()
    cam = PinholeCamera(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    # Our chain, as the service computes it: FK of the joint state, then the configured hand-eye transform.
    t_base_camera = kin.t_base_hand(q) @ loc.hand_eye.t_hand_camera
    eye = t_base_camera[:3, 3]
    fruits = [
        f
        for f in gt.fruits
        if f.amodal_mask is not None and f.amodal_mask.sum() >= cfg.min_amodal_px and f.occlusion_ratio >= 0
    ]
    predicted: list[np.ndarray] = []
    scores: list[float] = []
    if segmenter is not None:
        input_size = sizer(depth, intr.fx) if sizer is not None else None
        for inst in segmenter.segment(rgb, input_size):
            predicted.append(inst.full_mask(intr.height, intr.width))
            scores.append(inst.score)
    truth = [m for f in fruits if (m := f.amodal_mask) is not None]  # all of them: fruits have one
    matches = match_instances(predicted, truth, cfg.match_iou)
    for k, (f, amodal) in enumerate(zip(fruits, truth, strict=True)):
        centre = np.asarray(f.position_base, dtype=float)
        front = front_surface(centre, f.quat_xyzw, f.radii_m, eye)
        base = Record(seed, f.fruit_id, level_of(f.occlusion_ratio), float(f.occlusion_ratio), "ground_truth", "", "")
        for strategy in STRATEGIES:
            records.append(_localise(amodal, 1.0, depth, cam, t_base_camera, loc, strategy, base, centre, front))
        if segmenter is None:
            continue
        mbase = Record(**{**asdict(base), "source": "model"})
        if k not in matches:
            records.extend(Record(**{**asdict(mbase), "strategy": s, "status": "missed"}) for s in STRATEGIES)
            continue
        p, iou = matches[k]
        mbase.mask_iou = iou
        for strategy in STRATEGIES:
            records.append(
                _localise(predicted[p], scores[p], depth, cam, t_base_camera, loc, strategy, mbase, centre, front)
            )
    return records


def run_evaluation(cfg: EvalConfig, loc: LocalisationConfig | None = None, progress: bool = True) -> EvalResult:
    from tqdm import tqdm

    loc = loc or LocalisationConfig()
    kin = HandKinematics()
    segmenter = None
    sizer = None
    result = EvalResult(cfg)
    if cfg.model:
        from harvest_perception.config import PerceptionConfig
        from harvest_perception.input_size import InputSizer
        from harvest_perception.segment import Segmenter

        segmenter = Segmenter(cfg.model, input_size=0 if cfg.input_size in ("", "depth") else int(cfg.input_size))
        result.model_id = Path(cfg.model).name
        if cfg.input_size == "depth":
            d = PerceptionConfig()  # the service's defaults
            sizer = InputSizer(segmenter.input_hw[0], d.min_input_size, d.max_fruit_input_px, d.fruit_diameter_m)
    seeds = range(cfg.first_seed, cfg.first_seed + cfg.scenes)
    for seed in tqdm(seeds, desc="scenes", disable=not progress, unit="scene"):
        result.records.extend(evaluate_scene(seed, cfg, loc, kin, segmenter, sizer))
    if sizer is not None:
        log.info("input sizes chosen from the depth (size:frames): %s", sizer.summary())
    return result


# ---- summaries ------------------------------------------------------------------------------------------
@dataclass
class Summary:
    source: str
    strategy: str
    level: str
    n: int
    n_ok: int
    centre_median_mm: float
    centre_p90_mm: float
    front_median_mm: float
    front_p90_mm: float
    within_20mm: float  # share of all fruits (misses and rejects count as failures) with centre error <= 20 mm
    rejects: dict[str, int]


def summarise(records: Iterable[Record]) -> list[Summary]:
    recs = list(records)
    out = []
    for source in SOURCES:
        for strategy in STRATEGIES:
            for level in (*LEVELS, "all"):
                sel = [
                    r
                    for r in recs
                    if r.source == source and r.strategy == strategy and (level == "all" or r.level == level)
                ]
                if not sel:
                    continue
                ok = [r for r in sel if r.status == "ok"]
                ec = np.array([r.err_centre_mm for r in ok])
                ef = np.array([r.err_front_mm for r in ok])
                rejects: dict[str, int] = {}
                for r in sel:
                    if r.status != "ok":
                        rejects[r.status] = rejects.get(r.status, 0) + 1
                q = lambda a, p: float(np.percentile(a, p)) if a.size else math.nan  # noqa: E731
                out.append(
                    Summary(
                        source,
                        strategy,
                        level,
                        len(sel),
                        len(ok),
                        q(ec, 50),
                        q(ec, 90),
                        q(ef, 50),
                        q(ef, 90),
                        float(np.count_nonzero(ec <= 20.0)) / len(sel),
                        rejects,
                    )
                )
    return out


def markdown_table(summaries: list[Summary], source: str) -> str:
    rows = [s for s in summaries if s.source == source]
    if not rows:
        return ""
    head = (
        "| occlusion | strategy | fruits | localised | centre median (mm) | centre p90 (mm) | "
        "front median (mm) | front p90 (mm) | centre <= 20 mm | no target (reason: n) |"
    )
    lines = [head, "|" + "---|" * 10]
    order = {lv: i for i, lv in enumerate((*LEVELS, "all"))}
    for s in sorted(rows, key=lambda s: (order[s.level], s.strategy)):
        rej = ", ".join(f"{k}: {v}" for k, v in sorted(s.rejects.items())) or "-"
        lines.append(
            f"| {s.level} | {s.strategy} | {s.n} | {s.n_ok} | {s.centre_median_mm:.1f} | "
            f"{s.centre_p90_mm:.1f} | {s.front_median_mm:.1f} | {s.front_p90_mm:.1f} | "
            f"{100 * s.within_20mm:.0f} % | {rej} |"
        )
    return "\n".join(lines)


def plot(records: list[Record], path: Path) -> Path:
    """Box plots of the centre and front-surface errors per occlusion level, both strategies, per mask source."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sources = [s for s in SOURCES if any(r.source == s for r in records)]
    fig, axes = plt.subplots(len(sources), 2, figsize=(11, 3.6 * len(sources)), squeeze=False)
    colours = {"paper": "#d95f02", "robust": "#1b9e77"}
    for row, source in enumerate(sources):
        for col, (attr, title) in enumerate(
            (
                ("err_centre_mm", "centre estimate vs true centre"),
                ("err_front_mm", "front-surface estimate vs true front"),
            )
        ):
            ax = axes[row][col]
            for k, strategy in enumerate(STRATEGIES):
                data = [
                    [
                        getattr(r, attr)
                        for r in records
                        if r.source == source and r.strategy == strategy and r.level == lv and r.status == "ok"
                    ]
                    or [math.nan]
                    for lv in LEVELS
                ]
                pos = np.arange(len(LEVELS)) * 3 + k
                bp = ax.boxplot(
                    data, positions=pos, widths=0.8, patch_artist=True, showfliers=True, flierprops={"markersize": 2}
                )
                for patch in bp["boxes"]:
                    patch.set_facecolor(colours[strategy])
                    patch.set_alpha(0.7)
                ax.plot([], [], color=colours[strategy], lw=6, alpha=0.7, label=strategy)
            ax.set_xticks(np.arange(len(LEVELS)) * 3 + 0.5, LEVELS)
            ax.set_yscale("log")
            ax.axhline(20.0, color="grey", lw=0.8, ls="--")
            ax.set_ylabel("3D error (mm, log)")
            ax.set_title(f"{source.replace('_', ' ')} masks: {title}")
            ax.grid(axis="y", which="both", alpha=0.3)
            ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
