"""Localiser tests: headless GL for the simulator-backed tests (set before MuJoCo is first imported)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(scope="session")
def kinematics():
    from harvest_localiser.kinematics import PandaKinematics

    return PandaKinematics()
