"""The arm service on ``backend = "franka"`` against franky-sim: the real pinned pylibfranka, libfranka's own
network protocol (TCP + UDP at 1 kHz), a MuJoCo FR3 and its Franka Hand, all in separate processes.

What franky-sim does not model (it acknowledges set_collision_behavior and automatic_error_recovery, raises no
reflex, checks no limit) stays tested against the stand-in in tests/arm/test_franka.py."""

from __future__ import annotations

import logging
import signal
import threading
import time

import numpy as np
import pytest

from harvest.v1 import arm_pb2
from harvest_core.robot import ARM_JOINTS
from tests.helpers import wait_until

from .conftest import ROBOT

pytestmark = [pytest.mark.integration, pytest.mark.slow]
log = logging.getLogger(__name__)

TARGET = (0.60, 0.05, 0.55)  # a fixed fruit front point in front of the robot (base frame, m)
GOAL_TOL = 0.02  # ArmConfig.goal_tolerance_rad (0.01) at the goal, plus franky-sim's servo error when holding
PICK = ["home", "pre_grasp", "approach", "grasp", "retreat", "transport", "release", "return_home"]


def _succeeded(r: arm_pb2.ArmResult) -> None:
    assert r.kind == arm_pb2.RESULT_SUCCEEDED, f"{arm_pb2.FailureReason.Name(r.failure)}: {r.detail}"


def _steps(arm, cid: int, timeout: float = 240.0) -> tuple[list[str], arm_pb2.ArmResult]:
    steps: list[str] = []
    while True:
        r = arm.wait_result(cid, timeout, kinds=(arm_pb2.RESULT_STEP_DONE, *FINAL))
        if r.kind == arm_pb2.RESULT_STEP_DONE:
            steps.append(r.step)
            continue
        return steps, r


FINAL = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)


def _moving(arm, q0: np.ndarray, by: float = 0.05, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if float(np.max(np.abs(arm.q() - q0))) > by:
            return
    raise AssertionError("the robot never started moving")


def _still(arm, window_s: float = 0.5) -> float:
    """How far the robot moves in ``window_s`` (max over joints, rad), from the published joint states."""
    q0 = arm.q()
    time.sleep(window_s)  # a measurement window, not a synchronisation
    return float(np.max(np.abs(arm.q() - q0)))


def test_joint_states_home_move_joints_and_a_whole_pick(arm) -> None:
    # arm/joint_state from the backend's 1 kHz state, at the relay's rate, UTC-stamped
    # (the key delivers the latest only: the rate comes from the sequence numbers and stamps)
    first = arm.joint_state()
    time.sleep(1.0)  # a measurement window
    last = arm.joint_state()
    rate = (last.header.seq - first.header.seq) / ((last.header.stamp_ns - first.header.stamp_ns) / 1e9)
    assert rate >= 100, f"joint states at {rate:.0f} Hz"  # 200 Hz configured
    assert tuple(first.names) == ARM_JOINTS and first.header.robot_id == ROBOT
    assert abs(time.time_ns() - last.header.stamp_ns) < 1e9

    cid = arm.command(arm_pb2.ARM_COMMAND_HOME)
    _succeeded(arm.wait_result(cid))
    home = arm.q()

    goal = home + np.array([0.3, 0.0, 0.0, 0.2, 0.0, 0.0, -0.3])
    cid = arm.command(arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=goal.tolist())
    _succeeded(arm.wait_result(cid))
    np.testing.assert_allclose(arm.q(), goal, atol=GOAL_TOL)

    t0 = time.monotonic()
    steps, final = _steps(arm, arm.harvest(TARGET))
    wall = time.monotonic() - t0
    _succeeded(final)
    assert steps == PICK
    np.testing.assert_allclose(arm.q(), home, atol=GOAL_TOL)
    info = arm.health_info()
    log.info("pick in %.1f s wall; loop: %s", wall, {k: v for k, v in info.items() if k.startswith("loop_")})
    assert float(info["loop_cycles"]) > 1000
    assert float(info["loop_communication_errors"]) == 0
    # the Franka Hand in the arm's process held the GIL through every finger motion: 2081 periods missed in a
    # pick, the longest 798 ms; in its own process 16-55 (the loaded box's own gaps)
    assert float(info["loop_missed_cycles"]) < 500, info


def test_stop_holds_mid_motion(arm) -> None:
    _succeeded(arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME)))
    home = arm.q()
    cid = arm.command(arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=(home + np.r_[1.2, np.zeros(6)]).tolist())
    _moving(arm, home)
    arm.command(arm_pb2.ARM_COMMAND_STOP)
    r = arm.wait_result(cid)
    assert r.kind == arm_pb2.RESULT_FAILED, r
    assert _still(arm) < 5e-3
    q = arm.q()
    assert 0.05 < abs(q[0] - home[0]) < 1.15  # stopped midway
    _succeeded(arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME)))  # and moves again on the next command


def test_estop_latches_until_reset(arm) -> None:
    _succeeded(arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME)))
    home = arm.q()
    cid = arm.command(arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=(home + np.r_[1.2, np.zeros(6)]).tolist())
    _moving(arm, home)
    arm.command(arm_pb2.ARM_COMMAND_ESTOP, channel=arm.estops)
    r = arm.wait_result(cid)
    assert r.kind == arm_pb2.RESULT_FAILED and r.failure == arm_pb2.FAILURE_ESTOP, r
    assert _still(arm) < 5e-3
    held = arm.q()
    refused = arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME))
    assert refused.failure == arm_pb2.FAILURE_ESTOP, refused
    np.testing.assert_allclose(arm.q(), held, atol=5e-3)  # nothing moved while latched
    reset = arm.wait_result(
        arm.command(arm_pb2.ARM_COMMAND_RESET, channel=arm.resets), kinds=(arm_pb2.RESULT_ACCEPTED,)
    )
    assert "reset" in reset.detail, reset
    _succeeded(arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME)))
    np.testing.assert_allclose(arm.q(), home, atol=GOAL_TOL)


def test_deadman_when_the_robot_stops_answering(arm, franky) -> None:
    """franky-sim frozen (SIGSTOP) mid-motion: no state within the deadman fails the motion with
    FAILURE_NO_ROBOT_STATE; once it answers again libfranka's connection is re-established by the recovery and the
    next command works."""
    _succeeded(arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME)))
    home = arm.q()
    cid = arm.command(arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=(home + np.r_[1.2, np.zeros(6)]).tolist())
    _moving(arm, home)
    franky.signal(signal.SIGSTOP)
    # the robot answers again after 5 s at the latest: a blocked arm must not wait on the test for ever
    threading.Timer(5.0, franky.signal, args=(signal.SIGCONT,)).start()
    try:
        t0 = time.monotonic()
        r = arm.wait_result(cid, 30.0)
        took = time.monotonic() - t0
        assert r.kind == arm_pb2.RESULT_FAILED and r.failure == arm_pb2.FAILURE_NO_ROBOT_STATE, r
        log.info("deadman on a silent robot: %.2f s (deadman_ms 1000)", took)
        # deadman_ms=1000, plus the time pylibfranka's readOnce waits for the silent robot holding the GIL (the
        # monitor cannot run meanwhile: docs/hardware.md)
        assert took < 1.0 + 4.0, f"the deadman took {took:.2f} s"
    finally:
        franky.signal(signal.SIGCONT)
    tries = []

    def home_succeeds():  # a command right after the robot answers again may find it still recovering: the next works
        tries.append(arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME)))
        return tries[-1].kind == arm_pb2.RESULT_SUCCEEDED

    wait_until(home_succeeds, 60.0, "a HOME that succeeds once the robot answers again", poll=0.5)
    _succeeded(tries[-1])


def test_a_frozen_commander_does_not_play_on(arm) -> None:
    """The arm service frozen (SIGSTOP) mid-motion: libfranka's loop stops with it and franky-sim holds the last
    command. When the service runs again, the loop's first cycle comes seconds after the previous one: the
    trajectory must not jump ahead to where it would be now; the robot holds where it is and the motion fails."""
    _succeeded(arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME)))
    home = arm.q()
    cid = arm.command(arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=(home + np.r_[1.2, np.zeros(6)]).tolist())
    _moving(arm, home)
    frozen_at = arm.q()  # the newest state published before the freeze
    arm.proc.send_signal(signal.SIGSTOP)
    time.sleep(1.5)  # the freeze itself: longer than the watchdog (0.5 s) and the stall bound (the deadman, 1 s)
    arm.proc.send_signal(signal.SIGCONT)
    r = arm.wait_result(cid)
    assert r.kind == arm_pb2.RESULT_FAILED, r
    log.info("after the freeze: %s %s", arm_pb2.FailureReason.Name(r.failure), r.detail)
    moved = _still(arm)
    assert moved < 0.05, (moved, r.detail, arm.log_tail())  # settling after the stop, no motion played on
    q = arm.q()
    # held near where it froze (the motion, 1.2 rad at ~0.9 rad/s, would otherwise have jumped ~1.3 s ahead)
    assert abs(q[0] - frozen_at[0]) < 0.1, (q[0], frozen_at[0])
    _succeeded(arm.wait_result(arm.command(arm_pb2.ARM_COMMAND_HOME)))
