"""Shared fixtures of the simulator tests: headless GL and one harvest scene per module (building and
rendering cost ~1 s on llvmpipe, so tests share scenes where they do not mutate them)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module")
def scene():
    from harvest_sim.scene import HarvestScene

    s = HarvestScene.from_seed(3)
    yield s
    s.close()
