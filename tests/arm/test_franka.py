"""The franka backend's real code paths against a pylibfranka stand-in (tests/arm/fake_pylibfranka.py) with
the pinned version's API surface: the 1 kHz loop, a whole pick, joint states over Zenoh, libfranka errors and
reflexes mapped to failure reasons, recovery, deadman, e-stop and workspace checks."""

from __future__ import annotations

import sys
import threading
import time

import numpy as np
import pytest

from harvest.v1 import arm_pb2, joint_pb2
from harvest_arm.backends.franka_errors import KNOWN, franka_error
from harvest_arm.config import ArmConfig
from harvest_arm.errors import Aborted, BackendError, EStopped, LimitViolation, NoRobotState, WorkspaceViolation

from . import fake_pylibfranka as fake

IP = "172.16.0.2"
TARGET = np.array([0.60, 0.05, 0.55])  # a fruit's front point in front of the robot


@pytest.fixture
def unit(monkeypatch):
    from harvest_arm.backends.franka import FrankaBackend

    monkeypatch.setitem(sys.modules, "pylibfranka", fake)
    monkeypatch.setattr(FrankaBackend, "hand_in_process", True)  # a child process would import the real one
    u = fake.ControlUnit(IP)
    monkeypatch.setitem(fake.CONTROL_UNITS, IP, u)
    return u


@pytest.fixture(scope="module")
def kin():
    """The FR3's limits: the robot the pinned pylibfranka (and the stand-in) drives."""
    from harvest_arm.kinematics import PandaKinematics
    from harvest_arm.limits import JointLimits

    return PandaKinematics(JointLimits.for_model("fr3"))


@pytest.fixture
def franka(unit, kin):
    from harvest_arm.backends.franka import FrankaBackend
    from harvest_arm.primitive import HarvestPrimitive

    backend = FrankaBackend(IP)
    backend.connect()
    # A 1 s deadman: this CI box (2 shared cores) can starve the Python 1 kHz thread for a few hundred ms;
    # on the robot PC the default 250 ms applies (docs/hardware.md, real-time needs).
    cfg = ArmConfig(backend="franka", franka_ip=IP, deadman_ms=1000.0)
    prim = HarvestPrimitive(cfg, backend, kinematics=kin)
    yield prim, backend, unit
    backend.disconnect()


def _wait(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    ev = threading.Event()
    while time.monotonic() < deadline:
        if predicate():
            return True
        ev.wait(0.01)
    raise AssertionError("condition not met within timeout")


# ---- the stand-in is the pinned pylibfranka, as far as the backend can tell ------------------------------
USED = {
    "Robot": [
        "read_once",
        "start_joint_position_control",
        "automatic_error_recovery",
        "stop",
        "set_collision_behavior",
    ],
    "ActiveControlBase": ["readOnce", "writeOnce"],
    "Gripper": ["read_once", "grasp", "move", "homing", "stop"],
    "GripperState": ["width", "max_width", "is_grasped"],
    "RobotState": ["q", "dq", "q_d", "robot_mode", "current_errors", "last_motion_errors", "time"],
    "Duration": ["to_sec"],
    "JointPositions": ["q", "motion_finished"],
}


def test_stand_in_matches_the_pinned_pylibfranka() -> None:
    real = pytest.importorskip("pylibfranka")
    from tests.conftest import REPO

    pin = [
        line
        for line in (REPO / "requirements/constraints.txt").read_text().splitlines()
        if line.startswith("pylibfranka==")
    ]
    assert pin == [f"pylibfranka=={real.__version__}"] and fake.__version__ == real.__version__
    for cls, members in USED.items():
        for m in members:
            assert hasattr(getattr(real, cls), m), f"pylibfranka.{cls}.{m} is gone"
            assert hasattr(getattr(fake, cls), m) or m in (
                "q",
                "motion_finished",
                "width",
                "max_width",
                "is_grasped",
                "dq",
                "q_d",
                "robot_mode",
                "current_errors",
                "last_motion_errors",
                "time",
            )
    for name in ("JointImpedance",):
        assert hasattr(real.ControllerMode, name) and hasattr(fake.ControllerMode, name)
    for name in ("kEnforce", "kIgnore"):
        assert hasattr(real.RealtimeConfig, name) and hasattr(fake.RealtimeConfig, name)
    for name in ("Idle", "Move", "Reflex", "UserStopped", "AutomaticErrorRecovery"):
        assert hasattr(real.RobotMode, name) and hasattr(fake.RobotMode, name)
    for exc in (
        "ControlException",
        "NetworkException",
        "CommandException",
        "InvalidOperationException",
        "RealtimeException",
        "FrankaException",
    ):
        assert issubclass(getattr(real, exc), Exception) and issubclass(getattr(fake, exc), Exception)
    errors = real.Errors()
    for name in set(fake.ERROR_NAMES) | set(KNOWN):
        assert hasattr(errors, name), f"pylibfranka.Errors has no {name}"
    assert len(real.JointPositions([0.0] * 7).q) == 7


# ---- the 1 kHz loop and a pick ---------------------------------------------------------------------------
@pytest.mark.slow
def test_a_pick_runs_at_1khz_on_the_stand_in(franka) -> None:
    prim, backend, unit = franka
    t0, n0 = time.monotonic(), backend.control_periods
    report = prim.pick(TARGET)
    wall = time.monotonic() - t0
    rate = (backend.control_periods - n0) / wall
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
    assert rate > 500, f"control loop at {rate:.0f} Hz"  # 1 kHz nominal; a loaded CI box may lose ticks
    np.testing.assert_allclose(unit.q, prim.home_q, atol=prim.cfg.goal_tolerance_rad)
    assert not backend.failures and unit.recoveries == 0
    st = backend.read_state(0.1)
    assert abs(time.time_ns() - st.stamp_ns) < 0.1e9  # stamped on the UTC robot clock


# ---- libfranka errors and reflexes -----------------------------------------------------------------------
def _move_with(prim, unit, error: str, after_s: float = 0.15):
    """Inject ``error`` ``after_s`` into the motion (once the trajectory is running on the robot)."""
    backend = prim.backend

    def trigger() -> None:
        _wait(lambda: backend._traj is not None, timeout=10.0)
        time.sleep(after_s)  # the fault injected this far into the motion
        unit.inject(error)

    threading.Thread(target=trigger, daemon=True).start()
    q_goal = prim.home_q + np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # ~2 s: the reflex comes mid-motion
    prim.move_joints(q_goal)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("error", "exc", "reason", "words"),
    [
        ("joint_reflex", Aborted, arm_pb2.FAILURE_ABORTED, "collision reflex"),
        ("cartesian_reflex", Aborted, arm_pb2.FAILURE_ABORTED, "collision reflex"),
        ("joint_motion_generator_velocity_limits_violation", LimitViolation, arm_pb2.FAILURE_LIMITS, "limit reflex"),
        ("power_limit_violation", LimitViolation, arm_pb2.FAILURE_LIMITS, "limit reflex"),
        ("communication_constraints_violation", NoRobotState, arm_pb2.FAILURE_NO_ROBOT_STATE, "connection lost"),
        ("user_stop", EStopped, arm_pb2.FAILURE_ESTOP, "user stop"),
    ],
)
def test_reflexes_map_to_failure_reasons_and_recover(franka, error, exc, reason, words) -> None:
    prim, backend, unit = franka
    with pytest.raises(exc, match=words) as info:
        _move_with(prim, unit, error)
    assert info.value.failure == reason
    if error == "user_stop":  # recovery waits for the button; the arm holds meanwhile
        assert unit.mode == fake.RobotMode.UserStopped
    _wait(lambda: unit.recoveries == 1 and unit.controlling)
    prim.move_joints(prim.home_q)  # holding again, and commands work after the recovery
    np.testing.assert_allclose(unit.q, prim.home_q, atol=prim.cfg.goal_tolerance_rad)


@pytest.mark.slow
def test_deadman_when_the_state_stream_freezes(franka) -> None:
    prim, backend, unit = franka
    prim.move_joints(prim.home_q)
    threading.Timer(0.3, unit.freeze).start()
    t0 = time.monotonic()
    with pytest.raises(NoRobotState):
        prim.move_joints(prim.home_q + np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5]))
    assert time.monotonic() - t0 < 0.3 + prim.deadman_s + 0.5
    unit.freeze(False)


@pytest.mark.slow
def test_network_loss_is_no_robot_state(franka) -> None:
    prim, backend, unit = franka
    threading.Timer(0.3, unit.cut).start()
    with pytest.raises(NoRobotState, match="connection lost|no fresh"):
        prim.move_joints(prim.home_q + np.array([0.4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    with pytest.raises(NoRobotState):
        _wait(lambda: backend.read_state(max_age_s=0.2) is None, timeout=1.0)


@pytest.mark.slow
def test_estop_holds_the_arm_within_a_control_period(franka) -> None:
    prim, backend, unit = franka
    prim.move_joints(prim.home_q)
    threading.Timer(0.4, prim.estop.trigger, args=("test button",)).start()
    with pytest.raises(EStopped):
        prim.move_joints(prim.home_q + np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    q_stop = np.array(unit.q)
    time.sleep(0.3)  # a window in which a resumed trajectory would move the arm
    np.testing.assert_allclose(unit.q, q_stop, atol=0.02)  # held where it was
    assert float(np.max(np.abs(np.array(unit.q) - prim.home_q))) > 0.05  # it had moved and stopped midway


@pytest.mark.slow
def test_the_robot_holds_when_the_service_loop_stops_beating(franka) -> None:
    """A frozen commander whose process still runs (its monitor thread, the 1 kHz loop) must not let the robot
    play on: the in-process watchdog holds it when the service loop's beats stop."""
    prim, backend, unit = franka
    beating = threading.Event()
    beating.set()
    done = threading.Event()

    def service_loop() -> None:  # what the arm service's main loop does every heartbeat period
        while not done.is_set():
            if beating.is_set():
                backend.watchdog.beat()
            done.wait(0.02)

    threading.Thread(target=service_loop, daemon=True).start()
    try:
        prim.move_joints(prim.home_q)
        threading.Timer(0.4, beating.clear).start()  # the loop freezes 0.4 s into a ~2 s move
        t0 = time.monotonic()
        with pytest.raises(Aborted, match="robot-side watchdog: no heartbeat from the arm service loop"):
            prim.move_joints(prim.home_q + np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
        assert time.monotonic() - t0 < 0.4 + backend.watchdog.period_s + 0.5
        q_stop = np.array(unit.q)
        time.sleep(0.3)  # a window in which a resumed trajectory would move the arm
        np.testing.assert_allclose(unit.q, q_stop, atol=0.02)  # held where it was
        assert float(np.max(np.abs(q_stop - prim.home_q))) > 0.05  # it had moved and stopped midway
        assert backend.watchdog_stops == 1
        with pytest.raises(Aborted, match="waiting for the service loop"):  # nothing moves until it beats
            prim.move_joints(prim.home_q)
        beating.set()
        _wait(lambda: not backend.watchdog.tripped)
        prim.move_joints(prim.home_q)
        np.testing.assert_allclose(unit.q, prim.home_q, atol=prim.cfg.goal_tolerance_rad)
    finally:
        done.set()


def test_a_reflex_while_holding_refuses_the_next_motion(franka) -> None:
    prim, backend, unit = franka
    unit.inject("joint_reflex")  # while holding: nobody is waiting for a state of a motion
    _wait(lambda: not backend._controlling)
    with pytest.raises(Aborted, match="collision reflex"):  # reported to the next command, not swallowed
        prim.move_joints(prim.home_q)
    _wait(lambda: unit.recoveries == 1 and backend._controlling)
    prim.move_joints(prim.home_q)


def test_workspace_violation_before_anything_moves(franka) -> None:
    prim, backend, unit = franka
    q0 = list(unit.q)
    with pytest.raises(WorkspaceViolation):
        prim.pick(np.array([1.5, 0.0, 0.5]))
    assert unit.q == q0


def test_connect_sets_the_collision_thresholds(franka) -> None:
    from harvest_arm.backends.franka import COLLISION_TORQUE_NM

    prim, backend, unit = franka
    assert unit.collision == (list(COLLISION_TORQUE_NM), list(COLLISION_TORQUE_NM))


def test_no_control_unit_is_a_backend_error(unit) -> None:
    from harvest_arm.backends.franka import FrankaBackend

    with pytest.raises(BackendError, match="10.9.9.9"):
        FrankaBackend("10.9.9.9").connect()


def test_error_mapping_reads_the_state_flags() -> None:
    state = fake.ControlUnit("x").state()
    state.last_motion_errors = fake.Errors({"tau_j_range_violation"})
    err = franka_error(fake.ControlException("libfranka: Move command aborted: motion aborted by reflex!"), state)
    assert isinstance(err, LimitViolation) and "tau_j_range_violation" in str(err)
    assert isinstance(franka_error(fake.NetworkException("UDP receive: Timeout")), NoRobotState)
    assert type(franka_error(fake.CommandException("rejected"))) is BackendError


# ---- the service publishes the robot's joint states ------------------------------------------------------
@pytest.mark.slow
def test_service_publishes_joint_states_at_200hz(unit, router_endpoint, client_session) -> None:
    from harvest_arm.service import SPEC
    from harvest_core.keys import stream
    from harvest_core.service import run_service
    from harvest_core.session import ZenohSettings

    cfg = ArmConfig(robot_id="testbot", backend="franka", franka_ip=IP, zenoh=ZenohSettings(connect=[router_endpoint]))
    got: list[joint_pb2.JointState] = []
    sub = client_session.declare_subscriber(
        stream("joint_state").key("testbot"),
        lambda s: got.append(joint_pb2.JointState.FromString(s.payload.to_bytes())),
    )
    stop = threading.Event()
    thread = threading.Thread(target=run_service, args=(SPEC, cfg, stop), daemon=True)
    thread.start()
    try:
        _wait(lambda: len(got) >= 10, timeout=20.0)
        n0, t0 = len(got), time.monotonic()
        time.sleep(1.0)  # a measurement window for the state rate
        rate = (len(got) - n0) / (time.monotonic() - t0)
    finally:
        stop.set()
        thread.join(timeout=10)
        sub.undeclare()
    assert rate >= 100, f"joint states at {rate:.0f} Hz"
    js = got[-1]
    assert list(js.names) == [f"panda_joint{i}" for i in range(1, 8)]
    np.testing.assert_allclose(js.position_rad, unit.q, atol=1e-3)
    stamps = [m.header.stamp_ns for m in got]
    assert stamps == sorted(stamps) and abs(time.time_ns() - stamps[-1]) < 1e9
    assert [m.header.seq for m in got[:5]] == list(range(5))


def test_the_robot_side_refuses_a_trajectory_beyond_the_fr3_limits(franka) -> None:
    """The franka backend checks the curve it plays (linear between samples) like the simulator does."""
    from harvest_arm.planning import SampledTrajectory

    prim, backend, unit = franka
    q0 = np.array(unit.q)
    t = np.arange(10) * 0.01

    def traj(positions) -> SampledTrajectory:
        z = np.zeros_like(positions)
        return SampledTrajectory(t[: len(positions)], positions, z, z, label="forged")

    fast = q0 + np.outer(t, np.r_[10.0, np.zeros(6)])  # 10 rad/s on joint 1: 4.6x the limit
    with pytest.raises(LimitViolation, match=r"joint 1 moves at 10.00 rad/s .*\(3.82x\)"):
        backend.send_trajectory(traj(fast))
    away = np.tile(q0 + np.r_[0.5, np.zeros(6)], (10, 1))  # a first sample 0.5 rad away: a jump
    with pytest.raises(LimitViolation, match=r"joint 1: the first step, from where the robot is, is \+0.500 rad"):
        backend.send_trajectory(traj(away))
    outside = np.tile(q0, (10, 1))
    outside[:, 3] = 0.5  # joint 4 must stay below -0.0698
    with pytest.raises(LimitViolation, match="joint 4 reaches 0.500 rad"):
        backend.send_trajectory(traj(outside))
    nan = np.tile(q0, (10, 1))
    nan[5, 2] = float("nan")
    with pytest.raises(LimitViolation, match="non-finite"):
        backend.send_trajectory(traj(nan))
    time.sleep(0.1)  # a window in which a refused trajectory would move the arm
    np.testing.assert_allclose(unit.q, q0, atol=1e-6)  # nothing moved
    assert backend._traj is None


def test_the_robot_side_checks_the_first_step_whatever_the_first_samples_time(franka) -> None:
    """Issue 31, attack 1: a trajectory of one sample, or a first sample, at t = 0, 1 rad away on joint 1. The
    franka backend plays the first sample at the next 1 kHz cycle: a step of 1000 rad/s. A first sample later
    than t = 0 is reached from where the robot is, and that segment is checked too (velocity, acceleration)."""
    from harvest_arm.backends.franka import first_step_violation
    from harvest_arm.planning import SampledTrajectory

    prim, backend, unit = franka
    q0 = np.array(unit.q)
    away = q0 + np.r_[1.0, np.zeros(6)]

    def traj(times, positions) -> SampledTrajectory:
        p = np.asarray(positions, float)
        return SampledTrajectory(np.asarray(times, float), p, np.zeros_like(p), np.zeros_like(p), label="forged")

    for t in ([0.0], [0.0, 1.0]):
        with pytest.raises(LimitViolation, match=r"joint 1: the first step, from where the robot is, is \+1.000 rad"):
            backend.send_trajectory(traj(t, [away] * len(t)))
    with pytest.raises(LimitViolation, match="joint 1 moves at"):
        backend.send_trajectory(traj([0.05], [away]))  # 20 rad/s from rest
    with pytest.raises(LimitViolation, match="joint 1 accelerates at"):
        backend.send_trajectory(traj([0.01, 0.02], [q0 + 0.01 * np.r_[1.0, np.zeros(6)]] * 2))  # 1 rad/s in 10 ms
    assert first_step_violation(away, q0) is not None and first_step_violation(q0 + 1e-3, q0) is None
    time.sleep(0.1)  # a window in which a refused trajectory would move the arm
    np.testing.assert_allclose(unit.q, q0, atol=1e-6)  # nothing moved
    assert backend._traj is None and not backend.failures


@pytest.mark.slow
def test_a_motion_interrupted_by_a_reflex_is_never_resumed_by_the_recovery(franka) -> None:
    """franky-sim raises no reflex: the stand-in's. After libfranka's automatic error recovery the robot holds
    where the reflex stopped it; only a new command (the operator's decision) moves it again."""
    prim, backend, unit = franka
    with pytest.raises(Aborted, match="collision reflex"):
        _move_with(prim, unit, "joint_reflex", after_s=0.3)
    _wait(lambda: unit.recoveries == 1 and backend._controlling)
    q_stop = np.array(unit.q)
    time.sleep(0.5)  # a window in which a resumed trajectory would move the arm
    np.testing.assert_allclose(unit.q, q_stop, atol=1e-3)
    assert backend._traj is None
    assert float(np.max(np.abs(q_stop - prim.home_q))) > 0.05  # it had moved and stopped midway


def test_a_start_a_few_mrad_from_the_command_is_blended_not_refused(kin) -> None:
    """franky-sim's servo stands a few mrad from its command under gravity, and the planner starts from the
    measured position: the backend refused every such move ("the first step ... 4.2 rad/s"). An offset up to
    BLEND_MAX_RAD is blended out over BLEND_S; a larger one is still refused."""
    from harvest_arm.backends.franka import BLEND_MAX_RAD, blend_start, exact_limits, trajectory_violation
    from harvest_arm.limits import JointLimits
    from harvest_arm.planning import plan_joint_move

    limits = JointLimits.for_model("fr3").scaled(0.4, 0.25, 0.05)
    q_meas = np.array(fake.START_Q)
    traj = plan_joint_move(q_meas, q_meas + np.r_[0.5, np.zeros(6)], limits, 0.01, label="move")
    fr3 = exact_limits("fr3")
    q_cmd = q_meas + np.r_[0.0, 0.004, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert "first step" in (trajectory_violation(traj, q_cmd, fr3) or "")
    blended = blend_start(traj, q_cmd)
    np.testing.assert_allclose(blended.positions[0], q_cmd)
    np.testing.assert_allclose(blended.positions[-1], traj.positions[-1])
    assert trajectory_violation(blended, q_cmd, fr3) is None
    far = q_meas + np.r_[0.0, 2 * BLEND_MAX_RAD, 0.0, 0.0, 0.0, 0.0, 0.0]
    assert blend_start(traj, far) is traj


def test_start_failures_keep_libfrankas_reason_and_add_the_fix() -> None:
    from harvest_arm.backends.franka import connect_error

    version = fake.FrankaException(
        "libfranka: Incompatible library version (server version: 5, library version: 10). Please check ..."
    )
    text = str(connect_error("172.16.0.2", version))
    assert "server version: 5, library version: 10" in text and "compatibility_with_images" in text
    text = str(connect_error("172.16.0.2", fake.NetworkException("libfranka: Connection to FCI refused.")))
    assert "Connection to FCI refused" in text and "activate FCI in Desk" in text
    text = str(connect_error("172.16.0.2", fake.RealtimeException("libfranka: Running kernel does not have ...")))
    assert "PREEMPT_RT" in text
    text = str(connect_error("172.16.0.2", fake.NetworkException("libfranka: Connection timeout")))
    assert "direct Ethernet link" in text and "172.16.0.2" in text
