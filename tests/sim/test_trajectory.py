"""Cubic Hermite trajectory playback in sim time."""

from __future__ import annotations

import numpy as np
import pytest

from harvest_sim.trajectory import JointTrajectory, TrajectoryError


def test_hermite_hits_waypoints_and_velocities():
    traj = JointTrajectory.create([0.5, 1.0], [[0.0, 1.0], [1.0, 2.0]], [[1.0, 0.0], [0.0, 0.0]])
    q, qd = traj.sample(0.5)
    assert np.allclose(q, [0.0, 1.0]) and np.allclose(qd, [1.0, 0.0])
    q, qd = traj.sample(1.0)
    assert np.allclose(q, [1.0, 2.0]) and np.allclose(qd, 0.0)
    q, _ = traj.sample(0.0, start_q=[-1.0, 0.0])
    assert np.allclose(q, [-1.0, 0.0])
    q, _ = traj.sample(5.0)
    assert np.allclose(q, [1.0, 2.0])


def test_hold_point():
    q, qd = JointTrajectory.hold([0.3, 0.2]).sample(2.0, start_q=[0, 0])
    assert np.allclose(q, [0.3, 0.2]) and np.allclose(qd, 0)


@pytest.mark.parametrize("times,positions", [([1.0, 0.5], [[0.0], [1.0]]), ([0.1], [[np.nan]]), ([], [])])
def test_malformed_trajectories_rejected(times, positions):
    with pytest.raises(TrajectoryError):
        JointTrajectory.create(times, positions)
