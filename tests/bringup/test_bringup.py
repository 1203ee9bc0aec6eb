from __future__ import annotations

import math
from importlib.resources import files

from harvest_bringup.experiment import TrialResult, summarise, to_markdown
from harvest_core.cli import discover_services
from harvest_core.launch import load_manifest
from tests.conftest import REPO


def _trial(k: int, level: str, picked: bool) -> TrialResult:
    return TrialResult(k, k, level, 0.3, picked, "picked" if picked else "arm_failed", "", "", 0.01 * k, 10.0, 20.0)


def test_summary_is_table_three():
    trials = [_trial(0, "zero", True), _trial(1, "zero", True), _trial(2, "high", False), _trial(3, "high", True)]
    rows = {r["level"]: r for r in summarise(trials)}
    assert (rows["zero"]["n_total"], rows["zero"]["n_picked"], rows["zero"]["H"]) == (2, 2, 1.0)
    assert rows["high"]["H"] == 0.5 and rows["all"]["H"] == 0.75
    assert math.isclose(rows["high"]["median_target_error_mm"], 30.0)
    md = to_markdown(summarise(trials), trials)
    assert "| high | 2 | 1 | 0.50 |" in md


def test_launch_manifests_name_installed_services():
    services = set(discover_services())
    for path in [files("harvest_bringup") / "manifests/demo.toml", *sorted((REPO / "deploy/launch").glob("*.toml"))]:
        manifest = load_manifest(path)
        for proc in manifest.processes:
            if proc.cmd[:2] == ["harvest", "run"]:
                assert proc.cmd[2] in services, f"{path}: {proc.cmd[2]} is not an installed service"
                assert proc.service == proc.cmd[2]
