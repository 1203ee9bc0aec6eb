"""The [train] commands, run where the extra is not installed, say which extra to install (no traceback)."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import subprocess_env

ABSENT = """
import sys, importlib.abc
class Absent(importlib.abc.MetaPathFinder):  # behave as if the [train] packages were not installed
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'torch', 'torchvision', 'ultralytics'}:
            raise ModuleNotFoundError(f"No module named '{name}'", name=name)
sys.meta_path.insert(0, Absent())
from harvest_core.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize(
    "argv",
    [
        ["train", "--epochs", "1"],
        ["export", "runs/none/best.pt", "--output", "x.onnx", "--model-id", "m"],
        ["arch"],
    ],
)
def test_a_train_command_without_the_extra_names_it(argv: list[str], tmp_path) -> None:
    out = subprocess.run(
        [sys.executable, "-c", ABSENT, *argv],
        capture_output=True,
        text=True,
        env=subprocess_env(),
        cwd=tmp_path,
        timeout=120,
    )
    assert out.returncode == 2, out.stderr[-2000:]
    assert "Traceback" not in out.stderr
    assert f"harvest {argv[0]} needs the [train] extra (" in out.stderr
    assert "pip install -c requirements/constraints.txt './services/perception[train]'" in out.stderr
