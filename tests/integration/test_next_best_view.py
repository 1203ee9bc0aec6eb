"""`harvest demo --views 3` across real processes (sim, oracle perception, localiser, arm, router): one seeded
high-occlusion scene whose first view is too occluded, so the trial looks again from a view the first depth image
predicts to be clearer, perceives there, fuses and picks; the trial record says so (docs/next-best-view.md), and so
do the ViewDecision messages on experiment/views that recordings and Foxglove draw."""

from __future__ import annotations

import json
import subprocess

import pytest

from harvest.v1 import views_pb2
from harvest_core.keys import stream
from harvest_core.pubsub import TypedSubscriber
from harvest_core.session import ZenohSettings, open_session
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import free_port

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_a_high_occlusion_trial_takes_a_second_view_and_records_it(tmp_path):
    run = tmp_path / "run"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    cmd = [
        HARVEST, "demo", "--perception", "oracle", "--levels", "high", "--trials-per-level", "1", "--seed", "100",
        "--views", "3", "--router", endpoint, "--out", str(tmp_path), "--run-dir", str(run),
    ]  # fmt: skip
    env = subprocess_env() | {"MUJOCO_GL": "egl", "PYOPENGL_PLATFORM": "egl"}
    err = tmp_path / "demo.err"
    with err.open("w") as err_file:
        demo = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=err_file, text=True)
        # the demo's router comes up within seconds; the look comes after a reset and a first view
        session = open_session(ZenohSettings(connect=[endpoint]), wait_s=60)
        vs = stream("views")
        decisions = TypedSubscriber(session, vs.key("panda0"), vs.message, vs.delivery, capacity=16)
        try:
            assert demo.wait(timeout=180) == 0, err.read_text()[-3000:]
            got = [item.message for item in iter(lambda: decisions.recv(timeout=1.0), None)]
        finally:
            demo.kill()
            decisions.close()
            session.close()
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

    # the decision as published: planned (candidates, none taken yet), then done (the views and the fusion)
    assert [d.phase for d in got] == [views_pb2.VIEW_PHASE_PLANNED, views_pb2.VIEW_PHASE_DONE], got
    planned, done_msg = got
    assert planned.reason == done_msg.reason == "occluded" and planned.trial == done_msg.trial
    assert len(planned.candidates) == rec["views"][0]["candidates"] == 16
    assert sum(c.chosen for c in planned.candidates) >= 1
    assert sum(bool(c.refused) for c in planned.candidates) == rec["views"][0]["unreachable"]
    assert [v.view for v in done_msg.views] == [v["view"] for v in rec["views"]]
    assert [v.outcome for v in done_msg.views] == [v["outcome"] for v in rec["views"]]
    assert done_msg.fused and done_msg.source_view == rec["target_view"]
    assert list(done_msg.fused_views) == rec["fused_views"]
    for v, r in zip(done_msg.views, rec["views"], strict=True):
        assert v.HasField("camera_pose_base")
        assert [v.camera_pose_base.position.x, v.camera_pose_base.position.y, v.camera_pose_base.position.z] == (
            pytest.approx(r["camera_base_m"], abs=1e-3)
        )
