"""lab/scripts/average-weights.py interpolates two checkpoints of one architecture into one `harvest export` reads."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("ultralytics")

REPO = Path(__file__).resolve().parents[3]
A = REPO / "services/perception/harvest_perception/models/gda-yolo11n.pt"  # the committed model ("model")


def _perturbed(src: Path, dst: Path) -> Path:
    """A second checkpoint of the same architecture: the committed one with noise on its EMA weights."""
    ck = torch.load(src, map_location="cpu", weights_only=False)
    m = ck["ema"] if ck.get("ema") is not None else ck["model"]
    gen = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for v in m.state_dict().values():
            if v.is_floating_point() and v.numel() > 1:
                v.add_(0.05 * torch.randn(v.shape, generator=gen).to(v.dtype))
    torch.save(ck, dst)
    return dst


def _weights(path: Path) -> dict:
    ck = torch.load(path, map_location="cpu", weights_only=False)
    m = ck["ema"] if ck.get("ema") is not None else ck["model"]
    return {k: v.float() for k, v in m.state_dict().items() if v.is_floating_point()}


@pytest.mark.slow  # trains two checkpoints (about 8 s)
def test_interpolation_lies_between_the_two_checkpoints(tmp_path):
    out = tmp_path / "mid.pt"
    b_pt = _perturbed(A, tmp_path / "b.pt")
    cmd = [
        sys.executable,
        str(REPO / "lab/scripts/average-weights.py"),
        str(A),
        str(b_pt),
        "--alpha",
        "0.25",
        "-o",
        str(out),
    ]
    subprocess.run(cmd, check=True, capture_output=True)
    a, b, mid = _weights(A), _weights(b_pt), _weights(out)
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
