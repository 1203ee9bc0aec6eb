"""`harvest demo --views 3` across real processes (sim, oracle perception, localiser, arm, router): one seeded
high-occlusion scene whose first view is too occluded, so the trial looks again from a view the first depth image
predicts to be clearer, perceives there, fuses and picks; the trial record says so (docs/next-best-view.md)."""

from __future__ import annotations

import json
import subprocess

import pytest

from tests.conftest import HARVEST, subprocess_env
from tests.helpers import free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_a_high_occlusion_trial_takes_a_second_view_and_records_it(tmp_path):
    run = tmp_path / "run"
    cmd = [
        HARVEST, "demo", "--perception", "oracle", "--levels", "high", "--trials-per-level", "1", "--seed", "100",
        "--views", "3", "--router", f"tcp/127.0.0.1:{free_port()}", "--out", str(tmp_path), "--run-dir", str(run),
    ]  # fmt: skip
    env = subprocess_env() | {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr[-3000:]
    [rec] = [json.loads(line) for line in (run / "trials.jsonl").read_text().splitlines() if line.strip()]
    assert json.loads((run / "run.json").read_text())["views"] == 3
    assert rec["look_reason"] == "occluded", rec
    assert rec["views_taken"] >= 2 and len(rec["views"]) >= 2
    first, *extra = rec["views"]
    assert first["view"] == 0 and first["occlusion_estimate"] > 0.5
    seen = [v for v in extra if v["outcome"] == "seen"]
    assert seen, f"no extra view saw the fruit: {extra}"
    for v in extra:
        assert v["move_s"] > 0 and (abs(v["yaw_deg"]) > 0 or abs(v["pitch_deg"]) > 0)
        assert v["predicted_exposure"] > first["predicted_exposure"], "views are chosen for what they expose"
    best = min(seen, key=lambda v: v["occlusion_estimate"])
    assert best["occlusion_estimate"] < first["occlusion_estimate"] - 0.2, "the second look sees more of it"
    assert best["true_occlusion"] is not None and best["true_occlusion"] < first["true_occlusion"]
    assert rec["target_view"] in rec["fused_views"] and rec["target_view"] >= 1
    assert rec["centre_error_mm"] is not None and rec["centre_error_mm"] < 10.0
    assert rec["look_s"] > 0
    assert rec["outcome"] != "no_target"
