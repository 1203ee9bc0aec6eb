"""Per-trial records of the harvesting experiment: what happened, how far off, and why it failed.

Pure (no Zenoh): :class:`TrialRecord` is one line of ``trials.jsonl``; :func:`classify` gives every failed
trial one class of a fixed set following the paper's failure taxonomy; :func:`summarise` and
:func:`to_markdown` make the Table III summary and the per-class counts. JSON never carries ``NaN`` (unknown
values are ``null``) and tables print ``-`` for them.

Failure classes (first that applies):

| class | when |
|---|---|
| ``detection`` | no valid mask of the target fruit: nothing detected, or the chosen instance is not the fruit (IoU < 0.5) |
| ``localisation`` | a mask of the fruit, but mask or depth put the target off the fruit (aim error > 20 mm, a missed grasp with aim error and closing-axis offset > 9 mm (the grasp's capture range), or no target) |
| ``planning`` | the arm refused the target: unreachable, IK, joint limits, workspace |
| ``grasp`` | the target was right but the fingers missed, or the fruit slipped / stayed on its fixture |
| ``transport`` | released from the fixture and held, but not in the basket at the end (dropped on the way) |
| ``timeout`` | no fresh target in time after a detection, no final result, a motion/settle timeout, lost robot state |
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

from harvest_bringup.stats import wilson_interval

LEVEL_ORDER = ("zero", "low", "medium", "high")
FAILURE_CLASSES = ("detection", "localisation", "grasp", "planning", "transport", "timeout")
DETECTION_IOU = 0.5  # the chosen instance is the target fruit when its amodal IoU reaches this
LOCALISATION_TOLERANCE_M = 0.020  # aim point farther than this from the true one: the target was off the fruit
# Measured capture range of the grasp along the fingers' closing axis (base y in the paper orientation): with
# the TCP more than this beside the fruit's centre one finger pushes the fruit off its fixture before the other
# touches it and the fruit squirts out (docs/experiment.md: picks <= 8.9 mm, misses on the fruit's mask >= 9.7 mm).
GRASP_CAPTURE_M = 0.009
CLOSING_AXIS = 1  # index of the closing axis in aim_offset_mm (base y)

# ArmResult failure names (harvest.v1.FailureReason) -> class
_PLANNING = {"FAILURE_UNREACHABLE", "FAILURE_IK", "FAILURE_LIMITS", "FAILURE_OUT_OF_WORKSPACE", "FAILURE_NO_TARGET"}
_TIMEOUT = {"FAILURE_TIMEOUT", "FAILURE_NO_ROBOT_STATE", "FAILURE_STALE_TARGET", "FAILURE_ABORTED"}


@dataclass
class TrialRecord:
    """One trial; ``None`` = unknown / not applicable (``null`` in JSON)."""

    trial: int
    seed: int
    level: str
    occlusion_ratio: float | None  # rendered in the home view by the simulator
    perception: str  # model | oracle
    model_id: str  # of the masks the target came from ("oracle" for the oracle)
    outcome: str  # picked | arm_failed | no_target | timeout
    failure_class: str | None  # one of FAILURE_CLASSES; None when picked
    arm_failure: str  # the arm's FailureReason name, or ""
    detail: str
    picked: bool = False
    detected: bool | None = None  # a mask of the target fruit (IoU >= DETECTION_IOU) in the target's frame
    mask_iou: float | None = None  # amodal IoU of the chosen instance vs the ground truth, target's frame
    n_instances: int | None = None  # instances in the target's frame
    picking_point_error_mm: float | None = None  # target point vs the true front surface at the picking pixel
    centre_error_mm: float | None = None  # localiser's centre estimate vs the true centre
    aim_error_mm: float | None = None  # the arm's aim point vs the true one (centre - r * approach axis)
    aim_offset_mm: list[float] | None = None  # TCP - fruit centre (base frame) when the fingers closed
    aim_lateral_mm: float | None = None  # the part of aim_offset across the approach axis
    fixture_peak_force_n: float | None = None
    fixture_released: bool | None = None
    released_at_s: float | None = None  # sim seconds after the reset
    step_s: dict[str, float] = field(default_factory=dict)  # the arm's robot-clock step durations
    cycle_s: float | None = None  # robot-clock seconds, sum of the steps
    reset_s: float | None = None  # wall: the reset query
    first_target_s: float | None = None  # wall: reset reply to the first fresh target
    motion_s: float | None = None  # wall: command to final result
    settle_s: float | None = None  # wall: final result to the end of the trial (ground-truth queries)
    wall_s: float | None = None
    scene_attempts: int = 1
    # next-best-view (docs/next-best-view.md); the defaults are a single-view trial
    views_taken: int = 1  # views the fruit was perceived from (1: the first only)
    look_reason: str | None = None  # why it looked again: missing, low_score, low_quality, occluded
    target_view: int | None = None  # the view the picked target came from (0: the first), when it looked
    fused_views: list[int] | None = None  # the views whose estimates were fused into the target
    fusion_spread_mm: float | None = None  # weighted RMS of the fused views' centres about the fused one
    look_s: float | None = None  # wall: planning, moving to and perceiving from the extra views
    target_refreshed: bool = False  # the fused target was older than its TTL: re-observed from the first view
    views: list[dict] = field(default_factory=list)  # one entry per view (docs/next-best-view.md)

    def to_json(self) -> str:
        return json.dumps(_clean(asdict(self)), allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict) -> TrialRecord:
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in d.items() if k in names})


def _clean(v):
    """NaN/inf -> None, recursively."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def classify(r: TrialRecord) -> str | None:
    """The failure class of a trial (None when the fruit was picked)."""
    if r.picked:
        return None
    if r.outcome == "timeout":
        return "timeout"
    if r.detected is False:
        return "detection"
    if r.outcome == "no_target":
        # detected = None: nothing was scored (no mask at all); True: masks but no target from them
        return "detection" if r.detected is None else "localisation"
    if r.aim_error_mm is not None and r.aim_error_mm > 1000 * LOCALISATION_TOLERANCE_M:
        return "localisation"
    if (
        r.arm_failure == "FAILURE_GRIPPER"
        and r.aim_offset_mm is not None
        and abs(r.aim_offset_mm[CLOSING_AXIS]) > 1000 * GRASP_CAPTURE_M
        and (r.aim_error_mm or 0.0) > 1000 * GRASP_CAPTURE_M
    ):
        return "localisation"  # the target put the fingers outside their capture range
    if r.arm_failure in _PLANNING:
        return "planning"
    if r.arm_failure in _TIMEOUT:
        return "timeout"
    if r.arm_failure == "FAILURE_GRIPPER":
        return "grasp"
    if r.fixture_released:
        return "transport"
    return "grasp"


# ---- trials.jsonl -----------------------------------------------------------------------------------------
class TrialLog:
    """``trials.jsonl``: one record appended (and flushed to disk) as each trial ends; read back to resume."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def load(self) -> list[TrialRecord]:
        if not self.path.is_file():
            return []
        out = []
        for line in self.path.read_text().splitlines():
            line = line.strip()
            if not line:
                continue
            try:
                out.append(TrialRecord.from_dict(json.loads(line)))
            except (json.JSONDecodeError, TypeError):  # a line cut by a kill: that trial runs again
                continue
        return out

    @property
    def rerun_path(self) -> Path:
        return self.path.with_name(self.path.stem + ".rerun.jsonl")

    def take_for_rerun(self, classes: Iterable[str]) -> list[TrialRecord]:
        """Move the records whose failure class (by this version) is in ``classes`` to ``trials.rerun.jsonl``
        (appended: every record ever replaced stays on disk) and rewrite ``trials.jsonl`` without them, so that a
        resumed run runs those trials again. Returns the records moved."""
        import os

        classes = set(classes)
        if not classes:
            return []
        keep: list[TrialRecord] = []
        moved: list[TrialRecord] = []
        for r in self.load():
            (moved if (classify(r) in classes) else keep).append(r)
        if not moved:
            return []
        with self.rerun_path.open("a") as f:
            for r in moved:
                f.write(r.to_json() + "\n")
            f.flush()
            os.fsync(f.fileno())
        tmp = self.path.with_suffix(".jsonl.tmp")
        tmp.write_text("".join(r.to_json() + "\n" for r in keep))
        os.replace(tmp, self.path)  # atomic: a kill leaves the old file or the new one
        return moved

    def reruns(self) -> list[TrialRecord]:
        """The records replaced by reruns so far (``trials.rerun.jsonl``)."""
        return TrialLog(self.rerun_path).load()

    def append(self, r: TrialRecord) -> None:
        import os

        with self.path.open("a") as f:
            f.write(r.to_json() + "\n")
            f.flush()
            os.fsync(f.fileno())


def rerun_summary(replaced: list[TrialRecord]) -> dict:
    """How many recorded trials were run again, per level and per class of the replaced record."""
    per_level: dict[str, int] = {}
    per_class: dict[str, int] = {}
    for r in replaced:
        per_level[r.level] = per_level.get(r.level, 0) + 1
        c = classify(r) or "picked"
        per_class[c] = per_class.get(c, 0) + 1
    return {"n": len(replaced), "per_level": per_level, "per_class": per_class, "trials": [r.trial for r in replaced]}


# ---- summary ------------------------------------------------------------------------------------------------
def _median(xs: Iterable[float | None]) -> float | None:
    v = sorted(x for x in xs if x is not None and math.isfinite(x))
    if not v:
        return None
    n = len(v)
    return v[n // 2] if n % 2 else 0.5 * (v[n // 2 - 1] + v[n // 2])


def _mean(xs: Iterable[float | None]) -> float | None:
    v = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(v) / len(v) if v else None


def summarise(records: list[TrialRecord]) -> list[dict]:
    """Table III rows per level (and 'all'): N_total, N_picked, H, failure counts per class, medians."""
    groups = [(lv, [r for r in records if r.level == lv]) for lv in LEVEL_ORDER]
    groups = [(lv, rs) for lv, rs in groups if rs]
    if records:
        groups.append(("all", list(records)))
    rows = []
    for level, rs in groups:
        picked = sum(r.picked for r in rs)
        ratios = [r.occlusion_ratio for r in rs if r.occlusion_ratio is not None and r.occlusion_ratio >= 0]
        rows.append(
            {
                "level": level,
                "n_total": len(rs),
                "n_picked": picked,
                "H": picked / len(rs),
                "H_ci95": list(wilson_interval(picked, len(rs))),
                "occlusion_min": min(ratios) if ratios else None,
                "occlusion_max": max(ratios) if ratios else None,
                "failures": {c: sum(r.failure_class == c for r in rs) for c in FAILURE_CLASSES},
                "median_mask_iou": _median(r.mask_iou for r in rs),
                "median_centre_error_mm": _median(r.centre_error_mm for r in rs),
                "median_aim_error_mm": _median(r.aim_error_mm for r in rs),
                "median_aim_lateral_mm": _median(r.aim_lateral_mm for r in rs),
                "mean_cycle_s": _mean(r.cycle_s for r in rs),
                "mean_wall_s": _mean(r.wall_s for r in rs),
            }
        )
    return rows


def timing_split(records: list[TrialRecord]) -> dict:
    """Mean wall seconds per trial by phase and trials per minute (the experiment benchmark)."""
    phases = ("reset_s", "first_target_s", "motion_s", "settle_s", "wall_s")
    out = {p: _mean(getattr(r, p) for r in records) for p in phases}
    looked = [r for r in records if r.views_taken > 1 or r.look_reason]
    if looked:  # next-best-view: the seconds a second look costs, over the trials that looked
        out["looked"] = len(looked)
        out["look_s"] = _mean(r.look_s for r in looked)
        out["views_per_look"] = _mean(float(r.views_taken) for r in looked)
    wall = sum(r.wall_s for r in records if r.wall_s)
    out["trials_per_minute"] = 60.0 * len(records) / wall if wall > 0 else None
    return out


def _fmt(v, spec: str = ".1f") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def to_markdown(rows: list[dict], records: list[TrialRecord], timing: dict | None = None) -> str:
    classes = " | ".join(FAILURE_CLASSES)
    lines = [
        f"| occlusion | N_total | N_picked | H | H 95 % (Wilson) | {classes} | mask IoU | centre err (mm) | "
        "aim err (mm) | cycle (s) |",
        "|---|---|---|---|---|" + "---|" * len(FAILURE_CLASSES) + "---|---|---|---|",
    ]
    for r in rows:
        level = r["level"]
        if r["occlusion_min"] is not None and level != "all":
            level += f" ({100 * r['occlusion_min']:.0f}-{100 * r['occlusion_max']:.0f} %)"
        counts = " | ".join(str(r["failures"][c]) for c in FAILURE_CLASSES)
        lines.append(
            f"| {level} | {r['n_total']} | {r['n_picked']} | {r['H']:.2f} | "
            f"{r['H_ci95'][0]:.2f}-{r['H_ci95'][1]:.2f} | {counts} | "
            f"{_fmt(r['median_mask_iou'], '.3f')} | {_fmt(r['median_centre_error_mm'])} | "
            f"{_fmt(r['median_aim_error_mm'])} | {_fmt(r['mean_cycle_s'])} |"
        )
    if timing:
        lines += [
            "",
            "| per trial (wall s) | reset | first target | motion | settle | total | trials/min |",
            "|---|---|---|---|---|---|---|",
            f"| mean | {_fmt(timing['reset_s'])} | {_fmt(timing['first_target_s'])} | {_fmt(timing['motion_s'])} | "
            f"{_fmt(timing['settle_s'])} | {_fmt(timing['wall_s'])} | {_fmt(timing['trials_per_minute'], '.2f')} |",
        ]
        if timing.get("looked"):
            lines += [
                "",
                f"Looked again (next-best-view) in {timing['looked']} trials: {_fmt(timing['views_per_look'])} views "
                f"each, {_fmt(timing['look_s'])} s per look (wall).",
            ]
    lines += [
        "",
        "| trial | level | seed | occlusion | outcome | class | IoU | centre err | aim err | aim lateral | "
        "fixture peak (N) | detail |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for t in records:
        occ = "-" if t.occlusion_ratio is None or t.occlusion_ratio < 0 else f"{100 * t.occlusion_ratio:.0f}%"
        detail = (t.detail or "").replace("|", "/")
        lines.append(
            f"| {t.trial} | {t.level} | {t.seed} | {occ} | {t.outcome} | {t.failure_class or '-'} | "
            f"{_fmt(t.mask_iou, '.3f')} | {_fmt(t.centre_error_mm)} | {_fmt(t.aim_error_mm)} | "
            f"{_fmt(t.aim_lateral_mm)} | {_fmt(t.fixture_peak_force_n)} | {detail} |"
        )
    return "\n".join(lines) + "\n"


def results_json(rows: list[dict], records: list[TrialRecord], meta: dict, timing: dict) -> str:
    doc = {"run": meta, "summary": rows, "timing": timing, "trials": [asdict(r) for r in records]}
    return json.dumps(_clean(doc), indent=2, allow_nan=False)
