"""The panda backend (the paper's FER Panda through panda-python's libfranka 0.9.2) against a stand-in with
libfranka 0.9's callback loop (tests/arm/fake_panda_py.py), and its API checked against the real panda-python
wheel: franky-sim serves libfranka's protocol version 10 only, so no server runs this backend's loop in CI
(tests/arm/franky/test_panda_on_franky.py shows the refusal; docs/hardware.md, what has run)."""

from __future__ import annotations

import inspect
import re
import threading
import time

import numpy as np
import pytest

from harvest.v1 import arm_pb2
from harvest_arm.backends.franka_errors import KNOWN, franka_error
from harvest_arm.config import ArmConfig
from harvest_arm.errors import Aborted, BackendError, EStopped, LimitViolation, NoRobotState
from harvest_core.errors import ConfigError

from . import fake_panda_py as fake
from . import fake_pylibfranka

IP = "172.16.0.3"
TARGET = np.array([0.60, 0.05, 0.55])


@pytest.fixture
def unit(monkeypatch):
    from harvest_arm.backends.panda import PandaBackend

    fake.install(monkeypatch)
    monkeypatch.setattr(PandaBackend, "hand_in_process", True)  # a child process would import the real one
    u = fake.unit(IP)
    monkeypatch.setitem(fake.CONTROL_UNITS, IP, u)
    return u


@pytest.fixture(scope="module")
def kin():
    from harvest_arm.kinematics import PandaKinematics
    from harvest_arm.limits import JointLimits

    return PandaKinematics(JointLimits.for_model("panda"))


@pytest.fixture
def panda(unit, kin):
    from harvest_arm.backends.panda import PandaBackend
    from harvest_arm.primitive import HarvestPrimitive

    backend = PandaBackend(IP)
    backend.connect()
    cfg = ArmConfig(backend="panda", franka_ip=IP, deadman_ms=1000.0)  # CI's deadman (docs/hardware.md)
    prim = HarvestPrimitive(cfg, backend, kinematics=kin)
    yield prim, backend, unit
    backend.disconnect()


def _wait(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    raise AssertionError("condition not met within timeout")


# ---- configuration ------------------------------------------------------------------------------------
def test_the_panda_backend_plans_for_the_fer_panda() -> None:
    from harvest_arm.backends.panda import PandaBackend
    from harvest_core.robot import PANDA_LIMITS

    cfg = ArmConfig(backend="panda", franka_ip=IP)
    assert cfg.model == "panda"
    np.testing.assert_allclose(PandaBackend(IP).limits.q_max, PANDA_LIMITS.q_max)
    with pytest.raises(ConfigError, match="robot_model"):
        ArmConfig(backend="panda", franka_ip=IP, robot_model="fr3")
    with pytest.raises(ConfigError, match="franka_ip"):
        ArmConfig(backend="panda")


# ---- the real wheel: every name and call shape the backend uses --------------------------------------
def _signature(fn) -> str:
    return (fn.__doc__ or "").strip().split("\n")[0]


def test_stand_in_matches_the_real_panda_py() -> None:
    """What the backend calls on ``panda_py.libfranka``, read from the installed wheel's pybind11 signatures
    (no robot needed): the names, the argument order and types, the return types."""
    real = pytest.importorskip("panda_py.libfranka")
    import panda_py

    from tests.conftest import REPO

    pins = (REPO / "requirements/constraints.txt").read_text().splitlines()
    assert f"panda-python=={panda_py.__version__}" in pins and fake.__version__ == panda_py.__version__
    ctl = _signature(real.Robot.control_joint_position)
    assert re.search(
        r"control_joint_position\(self: panda_py\.libfranka\.Robot, motion_generator_callback: "
        r"collections\.abc\.Callable\[\[panda_py\.libfranka\.RobotState, panda_py\.libfranka\.Duration\], "
        r"panda_py\.libfranka\.JointPositions\], controller_mode: panda_py\.libfranka\.ControllerMode = "
        r"<ControllerMode\.kJointImpedance: 0>, limit_rate: bool = True",
        ctl,
    ), ctl
    assert "franka_address: str, realtime_config: panda_py.libfranka.RealtimeConfig" in _signature(real.Robot.__init__)
    for name in ("read_once", "automatic_error_recovery", "stop", "server_version"):
        assert hasattr(real.Robot, name) and hasattr(fake.Robot, name), name
    assert "-> panda_py.libfranka.RobotState" in _signature(real.Robot.read_once)
    coll = real.Robot.set_collision_behavior.__doc__
    assert re.search(r'lower_torque_thresholds: .*"FixedSize\(7\)".*upper_force_thresholds: .*"FixedSize\(6\)"', coll)
    grasp = _signature(real.Gripper.grasp)
    assert re.search(
        r"grasp\(self: .*, width: .*, speed: .*, force: .*, epsilon_inner: .*, epsilon_outer: .*bool", grasp
    )
    assert re.search(r"move\(self: .*, width: .*, speed: .*\) -> bool", _signature(real.Gripper.move))
    assert "franka_address: str" in _signature(real.Gripper.__init__)
    for name in ("width", "max_width", "is_grasped"):
        assert hasattr(real.GripperState, name)
    for name in ("q", "dq", "robot_mode", "current_errors", "last_motion_errors", "control_command_success_rate"):
        assert hasattr(real.RobotState, name), name
    for name in ("kEnforce", "kIgnore"):
        assert hasattr(real.RealtimeConfig, name) and hasattr(fake.RealtimeConfig, name)
    assert hasattr(real.ControllerMode, "kJointImpedance") and hasattr(fake.ControllerMode, "kJointImpedance")
    for name in ("kIdle", "kMove", "kReflex", "kUserStopped", "kAutomaticErrorRecovery"):
        assert hasattr(real.RobotMode, name) and hasattr(fake.RobotMode, name), name
    assert real.RobotMode.kUserStopped.name == "kUserStopped"  # what franka_error reads (the k is dropped)
    jp = real.JointPositions([0.0] * 7)
    jp.motion_finished = True
    assert jp.motion_finished and len(jp.q) == 7
    assert "to_sec" in dir(real.Duration)
    # libfranka 0.9's error flags: every one the mapping reads except the two that came with later libfranka
    flags = {n for n in dir(real.Errors) if not n.startswith("_")}
    later = {"cartesian_spline_motion_generator_violation", "joint_via_motion_generator_planning_joint_limit_violation"}
    assert set(KNOWN) - flags == later
    assert set(fake_pylibfranka.ERROR_NAMES) <= flags
    # no exception classes are bound: libfranka's errors arrive as RuntimeError (the mapping reads the text)
    assert not [n for n in dir(real) if n.endswith("Exception")]
    assert inspect.isclass(real.Robot) and inspect.isclass(real.Gripper)


# ---- the 1 kHz callback loop and a pick ----------------------------------------------------------------
@pytest.mark.slow
def test_a_pick_on_the_callback_loop(panda) -> None:
    prim, backend, unit = panda
    t0, n0 = time.monotonic(), backend.control_periods
    report = prim.pick(TARGET)
    rate = (backend.control_periods - n0) / (time.monotonic() - t0)
    assert [s.step for s in report.steps] == [
        "home",
        "pre_grasp",
        "approach",
        "grasp",
        "retreat",
        "transport",
        "release",
        "return_home",
    ]
    assert rate > 500, f"control loop at {rate:.0f} Hz"
    np.testing.assert_allclose(unit.q, prim.home_q, atol=prim.cfg.goal_tolerance_rad)
    assert not backend.failures and unit.recoveries == 0
    assert backend.loop_stats()["cycles"] > 1000


def _move_with(prim, unit, error: str, after_s: float = 0.15):
    backend = prim.backend

    def trigger() -> None:
        _wait(lambda: backend._traj is not None, timeout=10.0)
        time.sleep(after_s)
        unit.inject(error)

    threading.Thread(target=trigger, daemon=True).start()
    prim.move_joints(prim.home_q + np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))


@pytest.mark.slow
@pytest.mark.parametrize(
    ("error", "exc", "reason", "words"),
    [
        ("joint_reflex", Aborted, arm_pb2.FAILURE_ABORTED, "collision reflex"),
        ("joint_motion_generator_velocity_limits_violation", LimitViolation, arm_pb2.FAILURE_LIMITS, "limit reflex"),
        ("communication_constraints_violation", NoRobotState, arm_pb2.FAILURE_NO_ROBOT_STATE, "connection lost"),
        ("user_stop", EStopped, arm_pb2.FAILURE_ESTOP, "user stop"),
    ],
)
def test_reflexes_map_as_on_the_franka_backend(panda, error, exc, reason, words) -> None:
    """libfranka 0.9's errors are plain RuntimeErrors and its modes k-prefixed: the same failure reasons."""
    prim, backend, unit = panda
    with pytest.raises(exc, match=words) as info:
        _move_with(prim, unit, error)
    assert info.value.failure == reason
    _wait(lambda: unit.recoveries == 1 and unit.controlling)
    q_stop = np.array(unit.q)
    time.sleep(0.3)  # recovered: holding where the reflex stopped it, the motion is not resumed
    np.testing.assert_allclose(unit.q, q_stop, atol=1e-3)
    assert backend._traj is None
    prim.move_joints(prim.home_q)  # a new command moves it again
    np.testing.assert_allclose(unit.q, prim.home_q, atol=prim.cfg.goal_tolerance_rad)


def test_user_stop_mode_of_libfranka_0_9_is_an_estop() -> None:
    state = fake_pylibfranka.ControlUnit("x").state()
    state.robot_mode = fake.RobotMode.kUserStopped
    assert isinstance(
        franka_error(RuntimeError("libfranka: Move command aborted: User Stop pressed!"), state), EStopped
    )
    assert isinstance(franka_error(RuntimeError("libfranka: UDP receive: Timeout")), NoRobotState)
    assert type(franka_error(RuntimeError("libfranka: command rejected"))) is BackendError


@pytest.mark.slow
def test_network_loss_is_no_robot_state(panda) -> None:
    prim, backend, unit = panda
    threading.Timer(0.3, unit.cut).start()
    with pytest.raises(NoRobotState, match="connection lost|no fresh"):
        prim.move_joints(prim.home_q + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))


@pytest.mark.slow
def test_estop_holds_the_arm(panda) -> None:
    prim, backend, unit = panda
    prim.move_joints(prim.home_q)
    threading.Timer(0.4, prim.estop.trigger, args=("test button",)).start()
    with pytest.raises(EStopped):
        prim.move_joints(prim.home_q + np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    q_stop = np.array(unit.q)
    time.sleep(0.3)
    np.testing.assert_allclose(unit.q, q_stop, atol=0.02)  # held where it was
    assert float(np.max(np.abs(q_stop - prim.home_q))) > 0.05  # it had moved and stopped midway


def test_the_robot_side_refuses_a_trajectory_beyond_the_panda_limits(panda) -> None:
    from harvest_arm.planning import SampledTrajectory

    prim, backend, unit = panda
    q0 = np.array(unit.q)
    t = np.arange(10) * 0.01
    outside = np.tile(q0, (10, 1))
    outside[:, 5] = 4.0  # the FR3 reaches 4.5169 rad on joint 6, the FER only 3.7525
    z = np.zeros_like(outside)
    with pytest.raises(LimitViolation, match="joint 6"):
        backend.send_trajectory(SampledTrajectory(t, outside, z, z, label="forged"))
    time.sleep(0.05)
    np.testing.assert_allclose(unit.q, q0, atol=1e-6)


def test_disconnect_ends_libfranka_0_9_loop_with_motion_finished(panda) -> None:
    prim, backend, unit = panda
    backend.disconnect()
    assert not unit.controlling and backend._thread is None


def test_no_control_unit_fails_at_start_with_the_fix(unit) -> None:
    from harvest_arm.backends.panda import PandaBackend

    with pytest.raises(BackendError, match=r"10\.9\.9\.9.*fix: .*FCI"):
        PandaBackend("10.9.9.9").connect()
