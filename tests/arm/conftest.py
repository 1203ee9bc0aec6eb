"""Shared fixtures of the arm tests: one pinocchio model per session (loading the URDF costs ~50 ms)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def kin():
    from harvest_arm.kinematics import PandaKinematics
    from harvest_arm.limits import FRANKA

    return PandaKinematics(FRANKA)


@pytest.fixture(scope="session")
def paper_rotation():
    from harvest_arm.kinematics import PAPER_RPY_RAD, rpy_matrix

    return rpy_matrix(*PAPER_RPY_RAD)
