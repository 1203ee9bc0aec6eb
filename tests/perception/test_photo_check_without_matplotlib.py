"""`harvest photo-check` in the runtime install (no matplotlib): the check runs, writes its figures, exits 0 and says
the plot was skipped and how to get it, instead of a ModuleNotFoundError after the whole check has run."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import cv2
import numpy as np
import pytest

SCRIPT = textwrap.dedent(
    """
    import sys

    class Block:
        def find_spec(self, name, path=None, target=None):
            if name == "matplotlib" or name.startswith("matplotlib."):
                raise ModuleNotFoundError(f"No module named {{name!r}} (blocked in this test)")
            return None

    sys.meta_path.insert(0, Block())
    from harvest_core.cli import main

    sys.exit(main(["photo-check", {photos!r}, "--fruit-px", "64", "--no-progress", "-o", {out!r}]))
    """
)


@pytest.mark.slow  # the CLI in a subprocess (about 2 s)
def test_photo_check_runs_and_skips_the_plot_without_matplotlib(tmp_path):
    d = tmp_path / "photos"
    d.mkdir()
    img = np.full((480, 640, 3), (40, 90, 40), np.uint8)
    cv2.circle(img, (200, 200), 32, (20, 130, 245), -1)
    cv2.imwrite(str(d / "p.png"), img)
    (d / "p.json").write_text(json.dumps({"boxes": [[168, 168, 232, 232]]}))
    out = tmp_path / "out"
    code = SCRIPT.format(photos=str(d), out=str(out))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr
    assert "matplotlib is not installed" in proc.stderr and "harvest-perception[plot]" in proc.stderr
    assert json.loads((out / "photo_check.json").read_text())[0]["labels"] == 1
    assert "| model | recall |" in proc.stdout
    assert not (out / "photo_check_pr.png").exists()
