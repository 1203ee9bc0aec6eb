"""scripts/average-weights.py interpolates two checkpoints of one architecture into one `harvest export` reads."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("ultralytics")

REPO = Path(__file__).resolve().parents[3]
A = REPO / "services/perception/harvest_perception/models/gda-yolo11n.pt"  # the committed model ("model")
B = REPO / "training/v2-sunlit/gda-yolo11n/portable.pt"  # phase 7 ("ema")


def _weights(path: Path) -> dict:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    m = ck["ema"] if ck.get("ema") is not None else ck["model"]
    return {k: v.float() for k, v in m.state_dict().items() if v.is_floating_point()}


@pytest.mark.slow  # trains two checkpoints (about 8 s)
def test_interpolation_lies_between_the_two_checkpoints(tmp_path):
    out = tmp_path / "mid.pt"
    cmd = [sys.executable, str(REPO / "scripts/average-weights.py"), str(A), str(B), "--alpha", "0.25", "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True)
    a, b, mid = _weights(A), _weights(B), _weights(out)
    assert a.keys() == mid.keys()
    changed = [k for k in a if not torch.equal(a[k], b[k])]
    assert changed  # two different models
    for k in changed:
        # half precision (as saved): a quarter of the way from A to B, to fp16 rounding
        assert torch.allclose(mid[k], 0.75 * a[k] + 0.25 * b[k], atol=2e-3, rtol=2e-3), k
    ck = torch.load(out, map_location="cpu", weights_only=False)
    assert ck["ema"] is None and ck["epoch"] == -1 and ck["interpolation"]["alpha"] == 0.25
    bad = subprocess.run([*cmd[:5], "1.5", "-o", str(out)], capture_output=True, text=True)
    assert bad.returncode == 2 and "--alpha must be in [0, 1]" in bad.stderr
