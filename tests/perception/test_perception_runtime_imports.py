"""The runtime never imports torch or Ultralytics: service, Segmenter and ``harvest segment`` work with them blocked."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

BLOCKED = ("torch", "torchvision", "ultralytics", "harvest_perception.train")

SCRIPT = textwrap.dedent(
    """
    import sys

    BLOCKED = {blocked!r}

    class Block:
        def find_spec(self, name, path=None, target=None):
            if any(name == b or name.startswith(b + ".") for b in BLOCKED):
                raise ImportError(f"blocked in this test: {{name}}")
            return None

    sys.meta_path.insert(0, Block())

    import numpy as np
    from harvest_core.cli import main
    from harvest_perception import service, cli, offline, segment
    from harvest_perception.segment import Segmenter

    seg = Segmenter({model!r})
    rgb = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    seg.segment(rgb)
    assert service.SPEC.name == "perception"
    rc = main(["segment", {image!r}, "--model", {model!r}, "--out", {out!r}, "--threads", "1"])
    assert rc == 0, rc
    loaded = [m for m in sys.modules if any(m == b or m.startswith(b + ".") for b in BLOCKED)]
    assert not loaded, loaded
    print("RUNTIME-OK")
    """
)


@pytest.mark.slow  # a fresh interpreter importing the runtime (about 2.5 s)
def test_runtime_works_with_torch_and_ultralytics_blocked(model_320, tmp_path):
    import cv2

    from tests.perception.seg_models import synthetic_scene

    image = tmp_path / "scene.png"
    cv2.imwrite(str(image), synthetic_scene(240, 320, seed=1))
    code = SCRIPT.format(blocked=BLOCKED, model=str(model_320), image=str(image), out=str(tmp_path / "out"))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "RUNTIME-OK" in proc.stdout


def test_the_block_really_blocks():
    code = SCRIPT.split("import numpy as np")[0].format(blocked=BLOCKED) + "\nimport torch\n"
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "blocked in this test: torch" in proc.stderr
