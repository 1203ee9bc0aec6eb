"""Bring-up tests: the localiser evaluation needs the hand kinematics (loads the URDF once per session)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def kinematics():
    from harvest_localiser.kinematics import HandKinematics

    return HandKinematics()
