"""What scripts/setup.sh installs is pinned, and the training set keeps torch's GPU-only packages out."""

from __future__ import annotations

import re

from tests.conftest import REPO


def _name(req: str) -> str:
    return re.split(r"[<>=!~\[; ]", req.strip(), maxsplit=1)[0].lower().replace("_", "-")


def _requirements(path) -> list[str]:
    return [ln.split("#")[0].strip() for ln in path.read_text().splitlines() if ln.split("#")[0].strip()]


PINS = {_name(r): r.split("==")[1] for r in _requirements(REPO / "requirements/constraints.txt")}
SETUP = (REPO / "scripts/setup.sh").read_text()
[NO_DEPS] = re.findall(r"--no-deps ([\w -]+)\n", SETUP)


def test_every_package_setup_names_is_pinned() -> None:
    train = [_name(r) for r in _requirements(REPO / "requirements/train.txt")]
    unpinned = [n for n in [*train, *NO_DEPS.split()] if n not in PINS and n != "setuptools"]
    assert not unpinned, unpinned
    assert {"torch", "torchvision", "ultralytics-opencv-headless", "ultralytics-thop"} == set(NO_DEPS.split())


def test_the_training_set_leaves_out_what_only_a_gpu_loads() -> None:
    train = {_name(r) for r in _requirements(REPO / "requirements/train.txt")}
    assert not train & {"triton", "cuda-toolkit", "cuda-bindings", "nvidia-cusolver", "nvidia-cuda-cupti", "torch"}
    assert "nvidia-cudnn-cu13" in train  # libtorch_cuda.so links it: `import torch` needs it


def test_make_demo_sets_up_the_runtime_and_make_test_everything() -> None:
    make = (REPO / "Makefile").read_text()
    assert re.search(r"^demo: setup-runtime\b", make, re.M) and re.search(r"^test: setup lint\b", make, re.M)
    assert "scripts/setup.sh runtime" in make and "scripts/setup.sh full" in make
    assert (REPO / ".ci/run").read_text().strip().endswith("make test")
