"""Localiser tests: one hand-kinematics model per session (loads the URDF)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def kinematics():
    from harvest_localiser.kinematics import HandKinematics

    return HandKinematics()
