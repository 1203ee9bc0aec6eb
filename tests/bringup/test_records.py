"""Per-trial records: failure classes, trials.jsonl (append, resume), summaries without NaN."""

from __future__ import annotations

import json
import math

import pytest

from harvest_bringup.experiment import HarvestExperiment, trial_seed
from harvest_bringup.records import (
    FAILURE_CLASSES,
    TrialLog,
    TrialRecord,
    classify,
    results_json,
    summarise,
    timing_split,
    to_markdown,
)


def rec(k: int = 0, level: str = "zero", **kw) -> TrialRecord:
    base = dict(
        trial=k,
        seed=k,
        level=level,
        occlusion_ratio=0.3,
        perception="oracle",
        model_id="oracle",
        outcome="picked",
        failure_class=None,
        arm_failure="",
        detail="",
        picked=True,
        detected=True,
        mask_iou=1.0,
        aim_error_mm=1.0,
        wall_s=12.0,
    )
    base.update(kw)
    r = TrialRecord(**base)
    r.failure_class = classify(r)
    return r


@pytest.mark.parametrize(
    ("kw", "cls"),
    [
        ({}, None),
        ({"picked": False, "outcome": "no_target", "detected": False, "mask_iou": 0.0}, "detection"),
        ({"picked": False, "outcome": "no_target", "detected": None, "mask_iou": None}, "detection"),
        ({"picked": False, "outcome": "no_target", "detected": True}, "localisation"),
        ({"picked": False, "outcome": "arm_failed", "detected": False, "mask_iou": 0.2}, "detection"),
        (
            {"picked": False, "outcome": "arm_failed", "arm_failure": "FAILURE_GRIPPER", "aim_error_mm": 35.0},
            "localisation",
        ),
        ({"picked": False, "outcome": "arm_failed", "arm_failure": "FAILURE_UNREACHABLE"}, "planning"),
        ({"picked": False, "outcome": "arm_failed", "arm_failure": "FAILURE_IK"}, "planning"),
        ({"picked": False, "outcome": "arm_failed", "arm_failure": "FAILURE_GRIPPER"}, "grasp"),
        (
            {"picked": False, "arm_failure": "FAILURE_GRIPPER", "aim_error_mm": 12.0, "aim_offset_mm": [-15, 11.0, 2]},
            "localisation",
        ),
        (
            {"picked": False, "arm_failure": "FAILURE_GRIPPER", "aim_error_mm": 12.0, "aim_offset_mm": [-15, 2.0, 11]},
            "grasp",
        ),
        ({"picked": False, "outcome": "arm_failed", "fixture_released": False}, "grasp"),
        ({"picked": False, "outcome": "arm_failed", "fixture_released": True}, "transport"),
        ({"picked": False, "outcome": "arm_failed", "arm_failure": "FAILURE_TIMEOUT"}, "timeout"),
        ({"picked": False, "outcome": "arm_failed", "arm_failure": "FAILURE_NO_ROBOT_STATE"}, "timeout"),
        ({"picked": False, "outcome": "timeout"}, "timeout"),
    ],
)
def test_every_failure_gets_one_class_of_the_fixed_set(kw, cls):
    r = rec(**kw)
    assert r.failure_class == cls
    assert r.failure_class is None or r.failure_class in FAILURE_CLASSES


def test_json_has_null_never_nan_and_tables_never_print_nan():
    rs = [
        rec(0, "zero", aim_error_mm=math.nan, mask_iou=None, occlusion_ratio=-1.0),
        rec(1, "high", picked=False, outcome="no_target", detected=False, mask_iou=0.0, wall_s=None),
    ]
    line = rs[0].to_json()
    assert "NaN" not in line and json.loads(line)["aim_error_mm"] is None
    rows = summarise(rs)
    doc = results_json(rows, rs, {"perception": "oracle"}, timing_split(rs))
    assert "NaN" not in doc and "Infinity" not in doc
    json.loads(doc)
    md = to_markdown(rows, rs, timing_split(rs))
    assert "nan" not in md.lower()
    assert "| high (30-30 %) | 1 | 0 | 0.00 | 0.00-0.79 | 1 | 0 | 0 | 0 | 0 | 0 |" in md


def test_summary_is_table_three_with_classes_per_level():
    rs = [
        rec(0, "zero"),
        rec(1, "zero"),
        rec(2, "high", picked=False, outcome="arm_failed", arm_failure="FAILURE_GRIPPER"),
        rec(3, "high"),
    ]
    rows = {r["level"]: r for r in summarise(rs)}
    assert (rows["zero"]["n_total"], rows["zero"]["n_picked"], rows["zero"]["H"]) == (2, 2, 1.0)
    assert rows["high"]["H"] == 0.5 and rows["all"]["H"] == 0.75
    assert rows["high"]["failures"]["grasp"] == 1 and rows["all"]["failures"]["grasp"] == 1
    assert sum(rows["zero"]["failures"].values()) == 0


def test_trial_log_appends_and_survives_a_cut_line(tmp_path):
    log = TrialLog(tmp_path / "trials.jsonl")
    log.append(rec(0))
    log.append(rec(1, "low"))
    with (tmp_path / "trials.jsonl").open("a") as f:
        f.write('{"trial": 2, "seed"')  # killed while writing
    back = log.load()
    assert [r.trial for r in back] == [0, 1] and back[1].level == "low"


class _FakeExperiment(HarvestExperiment):
    """run() without Zenoh: run_trial records what it was asked."""

    def __init__(self):
        self.ran = []

    def run_trial(self, trial, seed, level, target_timeout_s, pick_timeout_s):
        self.ran.append(trial)
        return rec(trial, level, seed=seed)


def test_run_resumes_after_the_recorded_trials(tmp_path):
    levels = ["zero", "low"]
    first = _FakeExperiment()
    log = TrialLog(tmp_path / "trials.jsonl")
    full = first.run(levels, 3, seed=100, on_record=log.append)
    assert first.ran == list(range(6))
    kept = log.load()[:4]  # the run was interrupted during trial 4
    again = _FakeExperiment()
    records = again.run(levels, 3, seed=100, done=kept)
    assert again.ran == [4, 5]
    assert [(r.trial, r.seed, r.level) for r in records] == [(r.trial, r.seed, r.level) for r in full]
    assert records[5].seed == trial_seed(100, 2, 5)


def test_rerun_moves_the_chosen_classes_aside_and_the_resumed_run_runs_only_them(tmp_path):
    """--rerun-classes timeout: the timed-out trials run again, the records they replace stay on disk."""
    log = TrialLog(tmp_path / "trials.jsonl")
    levels = ["zero", "low"]
    first = _FakeExperiment()
    for r in first.run(levels, 3, seed=100):
        if r.trial in (1, 4):  # the machine could not keep up: the target went stale
            r = rec(
                r.trial, r.level, seed=r.seed, picked=False, outcome="arm_failed", arm_failure="FAILURE_STALE_TARGET"
            )
        elif r.trial == 2:  # a real miss: stays
            r = rec(r.trial, r.level, seed=r.seed, picked=False, outcome="no_target", detected=False, mask_iou=None)
        log.append(r)
    assert classify(log.load()[1]) == "timeout" and classify(log.load()[2]) == "detection"
    assert log.take_for_rerun(()) == []
    moved = log.take_for_rerun(["timeout"])
    assert [r.trial for r in moved] == [1, 4]
    assert [r.trial for r in log.load()] == [0, 2, 3, 5] and [r.trial for r in log.reruns()] == [1, 4]
    again = _FakeExperiment()
    records = again.run(levels, 3, seed=100, done=log.load())
    assert again.ran == [1, 4] and [r.trial for r in records] == list(range(6))
    assert log.take_for_rerun(["timeout"]) == []  # nothing left to move: the archive is not touched again
    assert len(log.reruns()) == 2
    from harvest_bringup.records import rerun_summary

    assert rerun_summary(log.reruns()) == {
        "n": 2, "per_level": {"zero": 1, "low": 1}, "per_class": {"timeout": 2}, "trials": [1, 4]
    }  # fmt: skip


def test_rerun_classes_are_validated():
    from harvest_bringup.trial_config import TrialConfig
    from harvest_core.config import ConfigError

    assert TrialConfig(rerun_classes=("timeout", "planning")).rerun_classes == ("timeout", "planning")
    with pytest.raises(ConfigError, match="rerun_classes"):
        TrialConfig(rerun_classes=("stale",))


def test_a_level_run_alone_has_the_seeds_of_that_level_in_a_full_run():
    """`--levels high` must run the scenes of the high part of a full run: N=1 vs N=3 views, paired by seed."""
    full = {(r.level, r.trial, r.seed) for r in _FakeExperiment().run(["zero", "low", "medium", "high"], 3, seed=100)}
    alone = _FakeExperiment()
    high = {(r.level, r.trial, r.seed) for r in alone.run(["high"], 3, seed=100)}
    assert high == {x for x in full if x[0] == "high"} and alone.ran == [9, 10, 11]
