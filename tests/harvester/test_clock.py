"""The harvester stamps its commands on the robot clock, as the arm checks them (the simulator's clock is not
the wall clock: a wall-clock stamp is refused as far ahead of it)."""

from __future__ import annotations

from harvest_harvester.service import robot_clock_estimate


def test_the_robot_clock_is_the_newest_joint_state_plus_the_time_since_it_arrived():
    assert robot_clock_estimate(5_000_000_000, 100.0, 100.25) == 5_250_000_000
    assert robot_clock_estimate(5_000_000_000, 100.0, 99.0) == 5_000_000_000  # never before the state's own stamp
    assert robot_clock_estimate(0, 100.0, 101.0) == 0  # no clock yet: unstamped, the arm refuses it
