"""The interface every robot backend implements (sim over Zenoh, in-process sim, Franka).

Freshness is part of the interface: :meth:`ArmBackend.read_state` refuses a state older than ``max_age_s``
and :meth:`ArmBackend.wait_state` blocks (with a timeout) for a state newer than the one the caller has.
Time is the robot clock: a state's ``stamp_ns`` is sim time in simulation, the robot's time on hardware.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from harvest_arm.planning import SampledTrajectory
from harvest_core.heartbeat import HeartbeatWatchdog


@dataclass(frozen=True)
class RobotState:
    stamp_ns: int  # robot clock
    q: np.ndarray  # (7,) rad
    dq: np.ndarray  # (7,) rad/s
    gripper_width_m: float
    gripper_grasped: bool  # the fingers stopped on an object
    received_monotonic_s: float  # local monotonic time of arrival (deadman)
    gripper_busy: bool = False  # a gripper command is still running (drivers that know it)


class ArmBackend(ABC):
    """A robot arm with a parallel gripper, commanded by sampled joint trajectories."""

    name: str = "backend"
    # A backend that owns the robot in this process (franka) watches the service loop's heartbeat itself and
    # stops the robot without it; backends whose robot side is elsewhere (the simulator) leave it None.
    watchdog: HeartbeatWatchdog | None = None

    @abstractmethod
    def connect(self) -> None:
        """Open the connection; after this, states arrive."""

    @abstractmethod
    def disconnect(self) -> None:
        """Stop motion and release the connection (idempotent)."""

    @abstractmethod
    def read_state(self, max_age_s: float | None = None) -> RobotState:
        """The newest state; raises :class:`~harvest_arm.errors.NoRobotState` if there is none or it arrived
        more than ``max_age_s`` (local wall clock) ago."""

    @abstractmethod
    def wait_state(self, newer_than_ns: int, timeout_s: float) -> RobotState:
        """Block until a state with ``stamp_ns > newer_than_ns`` exists (at most ``timeout_s`` wall clock, else
        :class:`~harvest_arm.errors.NoRobotState`). Simulated backends may advance the simulation here."""

    def wait_live(self, timeout_s: float) -> bool:
        """Block while the states in hand are a backlog (delivered late, at once) rather than the live stream;
        True once live, False after ``timeout_s``. A backend that reads the robot itself has no backlog."""
        return True

    @abstractmethod
    def send_trajectory(self, trajectory: SampledTrajectory) -> None:
        """Start ``trajectory`` (replaces the one in progress; its time 0 is on receipt)."""

    @abstractmethod
    def stop(self, q_hold: np.ndarray | None = None) -> None:
        """Halt: hold ``q_hold`` (default: the latest measured position) from now on."""

    @abstractmethod
    def gripper(self, width_m: float, speed_m_s: float, force_n: float) -> None:
        """Command the fingers towards ``width_m``; they stop on contact, pushing with at most ``force_n``.
        Progress is visible in the states (``gripper_width_m``, ``gripper_grasped``)."""

    def __enter__(self) -> ArmBackend:
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.disconnect()
