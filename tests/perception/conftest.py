"""Fixtures for the perception runtime tests (helpers in ``seg_models.py``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests.perception.seg_models import Variant, export_variant, load_test_images  # noqa: E402


def _export(v: Variant) -> Path:
    try:
        return export_variant(v)
    except ImportError as exc:
        pytest.skip(f"exporting a test model needs the [train] extra: {exc}")


@pytest.fixture(scope="session")
def model_320() -> Path:
    """The default layout: 1 class, 32 coefficients, 320x320."""
    return _export(Variant())


@pytest.fixture(scope="session")
def model_rect_nm64() -> Path:
    """A layout far from the default: 3 classes, 64 coefficients (the GDA deep head), 256x416 input."""
    return _export(Variant(nc=3, nm=64, imgsz=(256, 416), seed=1))


@pytest.fixture(scope="session")
def images() -> list[tuple[str, np.ndarray]]:
    return load_test_images()


@pytest.fixture(scope="session")
def ultralytics_offline():
    """Ultralytics imported with its offline environment (no font or hub downloads), or the test skips."""
    from tests.perception.seg_models import CACHE, _offline_ultralytics

    try:
        _offline_ultralytics(CACHE)
        import ultralytics
    except ImportError as exc:
        pytest.skip(f"needs the [train] extra: {exc}")
    return ultralytics
