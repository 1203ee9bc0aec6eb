"""Experiment statistics: Wilson intervals, exact McNemar, R-squared (checked against textbook values)."""

from __future__ import annotations

import pytest

from harvest_bringup.stats import mcnemar_exact, r_squared, wilson_interval


def test_wilson_interval_textbook_values():
    # 50 of 54 (the paper's 92.59 %): Wilson 95 % = 0.8247 .. 0.9708
    lo, hi = wilson_interval(50, 54)
    assert lo == pytest.approx(0.8247, abs=5e-4) and hi == pytest.approx(0.9708, abs=5e-4)
    assert wilson_interval(0, 20) == pytest.approx((0.0, 0.1611), abs=5e-4)
    assert wilson_interval(20, 20)[1] == 1.0 and wilson_interval(20, 20)[0] == pytest.approx(0.8389, abs=5e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


def test_mcnemar_exact():
    a = [True] * 10 + [False] * 10
    b = [True] * 10 + [True] * 10  # b wins all 10 discordant pairs
    r = mcnemar_exact(a, b)
    assert (r["a_only"], r["b_only"]) == (0, 10) and r["p_value"] == pytest.approx(2 / 1024)
    assert mcnemar_exact(a, a)["p_value"] == 1.0
    # 3 vs 5 discordant: two-sided exact p = 2 * P(X <= 3), X ~ Bin(8, 0.5) = 2 * 93/256
    a = [True] * 3 + [False] * 5 + [True] * 4
    b = [False] * 3 + [True] * 5 + [True] * 4
    assert mcnemar_exact(a, b)["p_value"] == pytest.approx(2 * 93 / 256)
    with pytest.raises(ValueError):
        mcnemar_exact([True], [True, False])


def test_r_squared():
    assert r_squared([0, 1, 2, 3], [1, 3, 5, 7]) == pytest.approx(1.0)
    assert r_squared([0, 1, 2, 3], [1, -1, 1, -1]) == pytest.approx(0.2)
    assert r_squared([1, 2], [3, 4]) is None and r_squared([1, 1, 1], [1, 2, 3]) is None


def _rec(trial, seed, level, picked, cls=None):
    from harvest_bringup.records import TrialRecord

    return TrialRecord(
        trial=trial, seed=seed, level=level, occlusion_ratio=0.3, perception="model", model_id="m",
        outcome="picked" if picked else "no_target", failure_class=None if picked else (cls or "detection"),
        arm_failure="", detail="", picked=picked,
    )  # fmt: skip


def test_table3_from_runs_and_eval(tmp_path):
    import json

    from harvest_bringup.records import TrialLog
    from harvest_bringup.table3 import build_table3, main, to_markdown

    levels = ("zero", "low", "medium", "high")
    hits = {"gda": (5, 4, 2, 1), "yolo11n": (5, 4, 1, 0)}
    runs = {}
    for name, ks in hits.items():
        recs = [
            _rec(i, 100 + i, lv, i % 5 < k)
            for j, (lv, k) in enumerate(zip(levels, ks, strict=True))
            for i in range(5 * j, 5 * j + 5)
        ]
        runs[name] = recs
        d = tmp_path / name
        d.mkdir()
        for r in recs:
            TrialLog(d / "trials.jsonl").append(r)
    maps = {lv: {"map50": m, "map50_95": m / 2} for lv, m in zip(levels, (0.9, 0.8, 0.5, 0.3), strict=True)}
    t = build_table3(runs, {"gda": maps}, {"gda": [_rec(7, 107, "low", False, "timeout")]})
    gda = t["models"]["gda"]
    assert [r["rerun"] for r in gda["rows"]] == [0, 1, 0, 0]
    assert [r["picked"] for r in gda["rows"]] == [5, 4, 2, 1] and gda["rows"][0]["H"] == 1.0
    assert gda["r2_map50_H"] > 0.9 and t["models"]["yolo11n"]["r2_map50_H"] is None
    pair = t["paired"]["gda vs yolo11n"]
    assert pair["all"]["a_only"] == 2 and pair["all"]["b_only"] == 0
    md = to_markdown(t)
    assert "trials rerun" in md and "| gda | low | 1 | 0 | 0 | 0 | 0 | 0 | 1 |" in md
    assert "| gda | zero | 0.900 | 0.450 | 5 / 5 | 100.00 |" in md and "92.59" in md and "nan" not in md
    eval_json = tmp_path / "results.json"
    eval_json.write_text(json.dumps({"results": [{"model": "g", "dataset": lv, "mask": maps[lv]} for lv in levels]}))
    out = tmp_path / "t3"
    assert main(["--run", f"gda={tmp_path / 'gda'}", "--run", f"yolo11n={tmp_path / 'yolo11n'}", "--eval", str(eval_json),
                 "--eval-name", "gda=g", "-o", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "table3.json").read_text())["models"]["gda"]["rows"][2]["map50"] == 0.5
    # one results.json per model (each evaluated on its own) is the same as one file with both
    other = tmp_path / "results-b.json"
    other.write_text(json.dumps({"results": [{"model": "b", "dataset": lv, "mask": maps[lv]} for lv in levels]}))
    assert main(["--run", f"gda={tmp_path / 'gda'}", "--run", f"yolo11n={tmp_path / 'yolo11n'}", "--eval", str(eval_json),
                 "--eval", str(other), "--eval-name", "gda=g", "--eval-name", "yolo11n=b", "-o", str(out)]) == 0  # fmt: skip
    assert json.loads((out / "table3.json").read_text())["models"]["yolo11n"]["r2_map50_H"] is not None
    assert (out / "table3_h_vs_occlusion.png").stat().st_size > 1000 and (out / "table3_r2.png").is_file()
