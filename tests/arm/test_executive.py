"""Commands, queueing/refusal and target freshness, on the in-process simulator (no Zenoh)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

pytest.importorskip("harvest_sim.scene")

from harvest.v1 import arm_pb2, targets_pb2  # noqa: E402
from harvest_arm.backends.inprocess import InProcessSimBackend  # noqa: E402
from harvest_arm.config import ArmConfig  # noqa: E402
from harvest_arm.errors import NoTarget, StaleTarget  # noqa: E402
from harvest_arm.executive import ArmExecutive  # noqa: E402
from harvest_arm.primitive import HarvestPrimitive  # noqa: E402
from harvest_arm.safety import WorkspaceBox  # noqa: E402
from harvest_arm.targets import best_fresh_target  # noqa: E402


def _targets(stamp_ns, points, ttl_ns=1_000_000_000):
    msg = targets_pb2.PickingTargets(ttl_ns=ttl_ns)
    msg.header.stamp_ns = stamp_ns
    for i, p in enumerate(points):
        t = msg.targets.add(instance_id=i)
        t.point_base_m.x, t.point_base_m.y, t.point_base_m.z = p
    return msg


BOX = WorkspaceBox.from_bounds([0.05, -0.75, 0.15], [0.9, 0.6, 1.0])


def test_best_fresh_target_uses_the_robot_clock_and_skips_out_of_workspace():
    msg = _targets(5_000_000_000, [(2.0, 0, 0.5), (0.6, 0.0, 0.6), (0.5, 0.1, 0.6)])
    t = best_fresh_target(msg, now_ns=5_500_000_000, workspace=BOX, default_ttl_ns=1)
    assert t.instance_id == 1
    with pytest.raises(StaleTarget, match="1.001 s old"):
        best_fresh_target(msg, now_ns=6_001_000_000, workspace=BOX, default_ttl_ns=1)
    with pytest.raises(NoTarget, match="workspace"):
        best_fresh_target(_targets(0, [(2.0, 0, 0.5)]), now_ns=0, workspace=BOX, default_ttl_ns=1)
    with pytest.raises(NoTarget):
        best_fresh_target(None, now_ns=0, workspace=BOX, default_ttl_ns=1)


def test_an_unreachable_best_target_does_not_hide_a_reachable_one(kin):
    # inside the workspace box but 1.02 m from the shoulder (a false detection behind the tree)
    msg = _targets(0, [(0.888, 0.314, 0.714), (0.6, 0.0, 0.6)])
    assert best_fresh_target(msg, now_ns=0, workspace=BOX, default_ttl_ns=1).instance_id == 0
    t = best_fresh_target(msg, now_ns=0, workspace=BOX, default_ttl_ns=1, reachable=kin.within_reach)
    assert t.instance_id == 1
    with pytest.raises(NoTarget, match="within reach"):
        best_fresh_target(_targets(0, [(0.888, 0.314, 0.714)]), 0, BOX, 1, kin.within_reach)


def test_the_approach_aims_at_the_front_point_along_the_approach_axis():
    from harvest_arm.targets import aim_point

    t = targets_pb2.PickingTarget(fruit_radius_m=0.04)
    t.point_base_m.x, t.point_base_m.y, t.point_base_m.z = 0.55, -0.10, 0.75  # front point along the camera ray
    assert np.allclose(aim_point(t, np.array([1.0, 0.0, 0.0])), [0.55, -0.10, 0.75])  # no centre: picking point
    t.centre_base_m.x, t.centre_base_m.y, t.centre_base_m.z = 0.59, -0.117, 0.757
    assert np.allclose(aim_point(t, np.array([1.0, 0.0, 0.0])), [0.55, -0.117, 0.757])
    assert np.allclose(aim_point(t), [0.55, -0.10, 0.75])


class Harness:
    def __init__(self, kin, cfg: ArmConfig | None = None, seed: int = 5):
        from harvest_sim.scene import HarvestScene

        self.scene = HarvestScene.from_seed(seed, occlusion_levels=["zero"])
        self.cfg = cfg or ArmConfig()
        self.backend = InProcessSimBackend(self.scene, self.cfg.control_period_s)
        self.backend.connect()
        self.prim = HarvestPrimitive(self.cfg, self.backend, kinematics=kin)
        self.results: list[arm_pb2.ArmResult] = []
        self.done = threading.Condition()
        self.exe = ArmExecutive(self.prim, self._publish)
        self.exe.start()

    def _publish(self, r):
        with self.done:
            self.results.append(r)
            self.done.notify_all()

    def wait_final(self, command_id, timeout_s=60.0) -> arm_pb2.ArmResult:
        final = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)
        with self.done:
            ok = self.done.wait_for(
                lambda: any(r.command_id == command_id and r.kind in final for r in self.results), timeout_s
            )
        assert ok, f"no final result for command {command_id}: {self.results}"
        return next(r for r in self.results if r.command_id == command_id and r.kind in final)

    def fruit_point(self, i=0):
        f = self.scene.ground_truth(include_masks=False).fruits[i]
        return f.position_base - f.radii_m[0] * self.prim.approach_axis

    def close(self):
        self.exe.close()


def test_stale_command_target_is_never_executed(kin):
    h = Harness(kin)
    try:
        h.scene.step(1000)  # robot clock at 2 s
        cmd = arm_pb2.ArmCommand(
            command_id=1, type=arm_pb2.ARM_COMMAND_HARVEST, target_stamp_ns=500_000_000, target_ttl_ns=1_000_000_000
        )
        cmd.target.point_base_m.x, cmd.target.point_base_m.y, cmd.target.point_base_m.z = h.fruit_point()
        h.exe.on_command(cmd)
        r = h.wait_final(1)
        assert r.kind == arm_pb2.RESULT_FAILED and r.failure == arm_pb2.FAILURE_STALE_TARGET
        assert h.backend.sent == []  # the arm never moved
    finally:
        h.close()


def test_stale_stream_targets_are_ignored_and_fresh_ones_picked(kin):
    h = Harness(kin)
    try:
        h.scene.step(1000)
        h.exe.on_targets(_targets(0, [tuple(h.fruit_point())], ttl_ns=1_000_000_000))
        h.exe.on_command(arm_pb2.ArmCommand(command_id=2, type=arm_pb2.ARM_COMMAND_HARVEST))
        r = h.wait_final(2)
        assert r.failure == arm_pb2.FAILURE_STALE_TARGET and h.backend.sent == []
        h.exe.on_targets(_targets(h.scene.time_ns, [tuple(h.fruit_point())]))
        h.exe.on_command(arm_pb2.ArmCommand(command_id=3, type=arm_pb2.ARM_COMMAND_HARVEST))
        r = h.wait_final(3)
        assert r.kind == arm_pb2.RESULT_SUCCEEDED, r.detail
        steps = [x.step for x in h.results if x.command_id == 3 and x.kind == arm_pb2.RESULT_STEP_DONE]
        assert steps == ["home", "pre_grasp", "approach", "grasp", "retreat", "transport", "release", "return_home"]
        assert {t.step for t in r.timings} >= {"approach", "plan"}
        assert h.scene.ground_truth(include_masks=False).fruits[0].in_basket
    finally:
        h.close()


@pytest.mark.parametrize("policy", ["refuse", "queue"])
def test_a_command_while_busy_is_refused_or_queued_explicitly(kin, policy):
    h = Harness(kin, ArmConfig(busy_policy=policy))
    gate, started = threading.Event(), threading.Event()

    def hold_first_motion(be):  # keep the worker busy until the second command has been submitted
        started.set()
        gate.wait(10.0)

    h.backend.on_period = hold_first_motion
    try:
        q = h.prim.home_q + np.array([0.3, 0, 0, 0, 0, 0, 0])
        h.exe.on_command(
            arm_pb2.ArmCommand(command_id=10, type=arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=q.tolist())
        )
        assert started.wait(10.0)
        h.exe.on_command(arm_pb2.ArmCommand(command_id=11, type=arm_pb2.ARM_COMMAND_HOME))
        first = [r for r in h.results if r.command_id == 11]
        assert len(first) == 1
        if policy == "refuse":
            assert first[0].kind == arm_pb2.RESULT_REFUSED and first[0].failure == arm_pb2.FAILURE_BUSY
        else:
            assert first[0].kind == arm_pb2.RESULT_QUEUED
        h.backend.on_period = None
        gate.set()
        assert h.wait_final(10).kind == arm_pb2.RESULT_SUCCEEDED
        if policy == "queue":
            assert h.wait_final(11).kind == arm_pb2.RESULT_SUCCEEDED
    finally:
        gate.set()
        h.close()


def test_estop_command_refuses_motion_until_reset(kin):
    h = Harness(kin)
    try:
        h.exe.on_command(arm_pb2.ArmCommand(command_id=20, type=arm_pb2.ARM_COMMAND_ESTOP))
        h.exe.on_command(arm_pb2.ArmCommand(command_id=21, type=arm_pb2.ARM_COMMAND_HOME))
        r = h.wait_final(21)
        assert r.kind == arm_pb2.RESULT_REFUSED and r.failure == arm_pb2.FAILURE_ESTOP
        h.exe.on_command(arm_pb2.ArmCommand(command_id=22, type=arm_pb2.ARM_COMMAND_RESET))
        h.exe.on_command(arm_pb2.ArmCommand(command_id=23, type=arm_pb2.ARM_COMMAND_HOME))
        assert h.wait_final(23).kind == arm_pb2.RESULT_SUCCEEDED
    finally:
        h.close()


def test_a_command_that_overtakes_its_targets_waits_for_them(kin):
    h = Harness(kin)
    try:
        h.scene.step(1000)
        h.exe.on_targets(_targets(h.scene.time_ns, []))  # the frame before: nothing in view
        h.exe.on_command(arm_pb2.ArmCommand(command_id=4, type=arm_pb2.ARM_COMMAND_HARVEST))
        threading.Timer(0.3, lambda: h.exe.on_targets(_targets(h.scene.time_ns, [tuple(h.fruit_point())]))).start()
        r = h.wait_final(4)
        assert r.kind == arm_pb2.RESULT_SUCCEEDED, r.detail
        h.exe.on_targets(_targets(h.scene.time_ns, []))
        h.exe.on_command(arm_pb2.ArmCommand(command_id=5, type=arm_pb2.ARM_COMMAND_HARVEST))
        r = h.wait_final(5)  # nothing newer within target_wait_s: no target
        assert r.failure == arm_pb2.FAILURE_NO_TARGET
    finally:
        h.close()


def test_a_forged_future_target_set_neither_moves_the_arm_nor_shadows_real_targets(kin):
    """The attack: one PickingTargets stamped 2^63 with a 1 ns TTL made the arm ignore 20 s of real targets
    (it kept the largest stamp) and then move to the forged point (a negative age counted as fresh)."""
    h = Harness(kin)
    try:
        h.scene.step(1000)
        forged = _targets((1 << 63) - 1, [(0.5, 0.0, 0.6)], ttl_ns=1)
        h.exe.on_targets(forged)
        assert h.exe.rejected_targets["future_stamp"] == 1
        h.exe.on_command(arm_pb2.ArmCommand(command_id=4, type=arm_pb2.ARM_COMMAND_HARVEST))
        r = h.wait_final(4)
        assert r.kind == arm_pb2.RESULT_FAILED and r.failure == arm_pb2.FAILURE_NO_TARGET and h.backend.sent == []
        # a real set after the forged one is taken and picked
        h.exe.on_targets(_targets(h.scene.time_ns, [tuple(h.fruit_point())]))
        h.exe.on_command(arm_pb2.ArmCommand(command_id=5, type=arm_pb2.ARM_COMMAND_HARVEST))
        assert h.wait_final(5).kind == arm_pb2.RESULT_SUCCEEDED
    finally:
        h.close()


def test_a_future_stamped_command_target_is_refused(kin):
    h = Harness(kin)
    try:
        h.scene.step(1000)
        cmd = arm_pb2.ArmCommand(
            command_id=6, type=arm_pb2.ARM_COMMAND_HARVEST, target_stamp_ns=h.scene.time_ns + 5_000_000_000
        )
        cmd.target.point_base_m.x, cmd.target.point_base_m.y, cmd.target.point_base_m.z = h.fruit_point()
        h.exe.on_command(cmd)
        r = h.wait_final(6)
        assert r.failure == arm_pb2.FAILURE_STALE_TARGET and "in the future" in r.detail and h.backend.sent == []
    finally:
        h.close()


@pytest.mark.parametrize("n", [0, 6, 8])
def test_move_joints_of_the_wrong_length_is_refused_as_a_bad_command(kin, n):
    h = Harness(kin)
    try:
        cmd = arm_pb2.ArmCommand(command_id=30, type=arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=[0.0] * n)
        h.exe.on_command(cmd)
        r = h.wait_final(30)
        assert (r.kind, r.failure) == (arm_pb2.RESULT_REFUSED, arm_pb2.FAILURE_BAD_COMMAND)
        assert r.detail == f"MOVE_JOINTS needs 7 joint positions, got {n}"
        assert [x.kind for x in h.results if x.command_id == 30] == [arm_pb2.RESULT_REFUSED]  # never accepted
    finally:
        h.close()


def test_joint_state_order_rules():
    from harvest_arm.backends.base import RobotState
    from harvest_arm.backends.sim import state_order_problem

    q = np.zeros(7)
    last = RobotState(1_000_000_000, q, q, 0.0, False, 100.0)
    after = lambda stamp, mono: RobotState(stamp, q, q, 0.0, False, mono)  # noqa: E731
    assert state_order_problem(None, after(5, 0.0)) is None
    assert state_order_problem(last, after(1_010_000_000, 100.01)) is None
    assert state_order_problem(last, after(999_000_000, 100.01)) == "out_of_order"
    assert state_order_problem(last, after((1 << 63) - 1, 100.01)) == "future_stamp"
    # an unpaced simulator may run a few times faster than the wall clock
    assert state_order_problem(last, after(1_000_000_000 + 3_000_000_000, 101.0)) is None


def test_an_unknown_command_type_is_refused_as_a_bad_command(kin):
    h = Harness(kin)
    try:
        h.exe.on_command(arm_pb2.ArmCommand(command_id=31, type=99))
        r = h.wait_final(31)
        assert (r.kind, r.failure, r.detail) == (
            arm_pb2.RESULT_REFUSED,
            arm_pb2.FAILURE_BAD_COMMAND,
            "unknown command type 99",
        )
    finally:
        h.close()


def test_a_nan_anywhere_in_a_command_is_refused_as_a_bad_command(kin):
    h = Harness(kin)
    try:
        cmd = arm_pb2.ArmCommand(
            command_id=40, type=arm_pb2.ARM_COMMAND_MOVE_JOINTS, joint_position_rad=[0.0] * 6 + [float("nan")]
        )
        h.exe.on_command(cmd)
        r = h.wait_final(40)
        assert (r.kind, r.failure) == (arm_pb2.RESULT_REFUSED, arm_pb2.FAILURE_BAD_COMMAND) and "non-finite" in r.detail
        cmd = arm_pb2.ArmCommand(command_id=41, type=arm_pb2.ARM_COMMAND_HARVEST)
        cmd.target.point_base_m.x = float("inf")
        h.exe.on_command(cmd)
        assert h.wait_final(41).failure == arm_pb2.FAILURE_BAD_COMMAND and h.backend.sent == []
    finally:
        h.close()


def test_a_restarted_robot_clock_is_followed_once_confirmed_but_one_stale_state_is_not():
    from harvest_arm.backends.base import RobotState
    from harvest_arm.backends.sim import ClockRestartDetector, state_order_problem

    q = np.zeros(7)
    det = ClockRestartDetector()
    last = RobotState(50_000_000_000, q, q, 0.0, False, 100.0)
    stale = RobotState(1_000_000_000, q, q, 0.0, False, 100.01)  # one replayed old state
    assert state_order_problem(last, stale) == "out_of_order" and not det.confirms(stale)
    det.clear()  # a good state in between clears the run
    confirmed = [det.confirms(RobotState(i * 10_000_000, q, q, 0.0, False, 101.0 + i * 0.01)) for i in range(40)]
    assert confirmed.index(True) in (30, 31)  # 5 states and 0.3 s of wall time on the new timeline


def test_after_a_freeze_the_live_stream_is_followed_and_the_stale_backlog_is_not_trusted():
    """Found by the frozen-commander test: resumed after 2.5 s, the arm took a backlog of old states, refused the
    live stream as a jump ahead, and planned its next move from the stale (fresh-looking) state: the robot was
    0.25 rad elsewhere. Now: the stale state is distrusted within 50 ms and the live timeline followed once
    confirmed; one forged future state among real ones changes nothing."""
    import time as _time

    from harvest.v1 import joint_pb2
    from harvest_arm.backends.sim import ZenohSimBackend
    from harvest_arm.errors import NoRobotState
    from harvest_core import joints
    from harvest_core.pubsub import Received
    from harvest_core.stats import StreamCounters

    class Node:
        robot = "panda0"
        counters = StreamCounters("harvest/panda0/arm/joint_state")

        def counters_for(self, key):
            return self.counters

    backend = ZenohSimBackend(Node())

    def feed(stamp_ns: int) -> None:
        msg = joint_pb2.JointState(names=list(joints.ARM_JOINTS), position_rad=[0.0] * 7, velocity_rad_s=[0.0] * 7)
        msg.header.stamp_ns = stamp_ns
        backend._on_state(Received(msg, Node.counters.key, msg.ByteSize()))

    t_ns = 10_000_000_000
    for _ in range(5):  # live, 100 Hz
        t_ns += 10_000_000
        feed(t_ns)
        _time.sleep(0.01)  # a live 100 Hz stream
    feed(1 << 62)  # one forged far-future state among real ones
    for _ in range(10):
        t_ns += 10_000_000
        feed(t_ns)
        _time.sleep(0.01)  # a live 100 Hz stream
        assert backend.read_state(max_age_s=0.25).stamp_ns == t_ns
    assert Node.counters.drop_reasons["future_stamp"] == 1
    for _ in range(20):  # resumed from a freeze: the backlog arrives at once ...
        t_ns += 10_000_000
        feed(t_ns)
    t_ns += 2_500_000_000  # ... then the live stream, 2.5 s ahead
    distrusted_after = confirmed_after = None
    t0 = _time.monotonic()
    while _time.monotonic() - t0 < 2.0 and confirmed_after is None:
        t_ns += 10_000_000
        feed(t_ns)
        try:
            if backend.read_state(max_age_s=0.25).stamp_ns == t_ns:
                confirmed_after = _time.monotonic() - t0
        except NoRobotState as exc:
            assert "disagrees with the last one accepted" in str(exc)
            distrusted_after = distrusted_after or _time.monotonic() - t0
        _time.sleep(0.01)  # a live 100 Hz stream: the times to distrust and confirm are measured
    assert distrusted_after is not None and distrusted_after < 0.15
    assert confirmed_after is not None and 0.3 <= confirmed_after < 0.6
    assert Node.counters.drop_reasons["clock_jump"] == 1


def test_the_sim_backend_follows_a_robot_clock_that_jumped_ahead_once_confirmed(monkeypatch):
    """A replay restamped to the wall clock after a sim-time session: before, every state was future_stamp."""
    import types
    from collections import Counter

    from harvest_arm.backends import sim
    from harvest_core import joints

    wall = [100.0]
    monkeypatch.setattr(sim, "time", types.SimpleNamespace(monotonic=lambda: wall[0]))
    drops: Counter[str] = Counter()
    node = types.SimpleNamespace(
        counters_for=lambda key: types.SimpleNamespace(on_dropped=lambda reason: drops.update([reason]))
    )
    backend = sim.ZenohSimBackend(node)
    q = np.zeros(7)

    def feed(stamp_ns: int) -> None:
        msg = joints.joint_state_msg(q, np.zeros(7), stamp_ns, 0, "panda0", gripper_width_m=0.04)
        backend._on_state(types.SimpleNamespace(message=msg, key="harvest/panda0/arm/joint_state"))
        wall[0] += 0.01

    feed(10_000_000_000)  # sim time
    far = 1_700_000_000_000_000_000  # wall-clock stamps
    feed(far)  # one forged future state is refused, and the sim's next state clears the run
    feed(10_010_000_000)
    assert backend.read_state().stamp_ns == 10_010_000_000
    for i in range(40):
        feed(far + i * 10_000_000)
    assert backend.read_state().stamp_ns == far + 39 * 10_000_000
    assert drops["clock_jump"] == 1 and 5 <= drops["future_stamp"] <= 32


def test_a_command_at_rest_waits_one_deadman_for_a_fresh_state_after_a_pause():
    """Found by the perception-fault test: a HARVEST sent right after a simulator reset (whose pause left the
    arm's newest state 0.7-1 s old) failed at once with FAILURE_NO_ROBOT_STATE; the next state was 10 ms away.
    At rest the command now waits up to one deadman for it; with none, it still fails, naming the deadman."""
    import threading
    import types

    from harvest_arm.backends import sim
    from harvest_arm.errors import NoRobotState
    from harvest_arm.primitive import HarvestPrimitive
    from harvest_core import joints

    node = types.SimpleNamespace(counters_for=lambda key: types.SimpleNamespace(on_dropped=lambda reason: None))
    backend = sim.ZenohSimBackend(node)

    def feed(stamp_ns: int) -> None:
        msg = joints.joint_state_msg(np.zeros(7), np.zeros(7), stamp_ns, 0, "panda0", gripper_width_m=0.04)
        backend._on_state(types.SimpleNamespace(message=msg, key="harvest/panda0/arm/joint_state"))

    primitive = types.SimpleNamespace(backend=backend, deadman_s=0.25, _halt=lambda: None)
    start_state = HarvestPrimitive.start_state.__get__(primitive)
    primitive.current_state = HarvestPrimitive.current_state.__get__(primitive)
    feed(1_000_000_000)
    time.sleep(0.3)  # the pause: the newest state is older than the deadman
    with pytest.raises(NoRobotState):
        primitive.current_state()  # what the command met before
    threading.Timer(0.05, feed, args=(1_010_000_000,)).start()  # the stream resumes 50 ms later
    assert start_state().stamp_ns == 1_010_000_000
    time.sleep(0.3)  # no state for longer than the deadman: the thing under test
    with pytest.raises(NoRobotState, match="deadman"):  # no state comes: it fails, after one deadman
        start_state()


def _fed(det, start_ns: int, start_s: float, n: int, robot_dt_s: float, wall_dt_s: float) -> tuple[int, float]:
    """Feed ``n`` states ``robot_dt_s`` apart on the robot clock, arriving ``wall_dt_s`` apart; returns the next."""
    stamp, t = start_ns, start_s
    for _ in range(n):
        det.add(stamp, t)
        stamp, t = stamp + int(robot_dt_s * 1e9), t + wall_dt_s
    return stamp, t


@pytest.mark.parametrize("time_scale", [0.5, 1.0, 3.0, 8.0])
def test_a_backlog_after_a_freeze_is_told_from_the_live_stream_at_any_simulator_pace(time_scale):
    """The frozen-commander test, under load: the arm's first command after a freeze was planned from a state of
    the freeze's backlog and stamped with it, and the simulator refused it as stale. The detector flags the
    backlog whatever the pace (time_scale 8 is faster than MAX_CLOCK_RATE: the pace measured before the gap
    counts) and follows the live stream within about 50 ms of wall time."""
    from harvest_arm.backends.sim import BacklogDetector

    det = BacklogDetector()
    robot_dt, wall_dt = 0.01, 0.01 / time_scale  # 100 Hz on the robot clock
    stamp, t = _fed(det, 10_000_000_000, 100.0, int(1.0 / wall_dt), robot_dt, wall_dt)  # 1 s live
    assert not det.catching_up and det.live(t)
    t += 2.5  # frozen: nothing arrives; then the freeze's states at once, 0.1 ms apart
    stamp, t = _fed(det, stamp, t, int(2.5 * time_scale / robot_dt), robot_dt, 0.0001)
    assert det.catching_up and not det.live(t - 0.0001)
    assert det.pace == pytest.approx(time_scale, rel=0.02) and det.period_s == pytest.approx(wall_dt, rel=0.02)
    live = 0
    while det.catching_up:
        stamp, t = _fed(det, stamp, t, 1, robot_dt, wall_dt)
        live += 1
        assert live * wall_dt < 0.5, "the live stream was never followed"
    assert 0.03 <= live * wall_dt <= 0.08
    stamp, t = _fed(det, stamp, t, int(1.0 / wall_dt), robot_dt, wall_dt)
    t += 2.5
    stamp, t = _fed(det, stamp, t, 3, robot_dt, 0.0001)  # the next backlog
    assert det.pace == pytest.approx(time_scale, rel=0.02)  # measured on live states only


def test_a_pause_of_the_simulator_costs_one_window_and_batched_arrivals_are_no_backlog():
    from harvest_arm.backends.sim import BacklogDetector

    det = BacklogDetector()
    stamp, t = _fed(det, 0, 0.0, 100, 0.01, 0.01)
    for _ in range(50):  # the transport delivers states in pairs: jitter, not a backlog
        stamp, t = _fed(det, stamp, t, 2, 0.01, 0.0)
        t += 0.02
    assert not det.catching_up
    stamp, t = _fed(det, stamp, t + 0.8, 5, 0.01, 0.01)  # a scene reset paused the stream 0.8 s
    assert det.catching_up
    stamp, t = _fed(det, stamp, t, 8, 0.01, 0.01)
    assert not det.catching_up
    det.add(stamp + 10_000_000_000, t + 0.5)  # a restarted clock's first states are followed as live
    det.clear()
    assert not det.catching_up


def test_a_command_after_a_freeze_waits_for_the_live_stream_before_planning(monkeypatch):
    """The sim backend and the primitive together: during a backlog `current_state` (what a command is planned
    from and stamped with) waits; once live it returns the live state; a backlog that never ends fails the
    command with a reason instead of sending a stale one."""
    import threading
    import types

    from harvest_arm import primitive as primitive_mod
    from harvest_arm.backends import sim
    from harvest_arm.errors import NoRobotState
    from harvest_arm.primitive import HarvestPrimitive
    from harvest_core import joints

    node = types.SimpleNamespace(counters_for=lambda key: types.SimpleNamespace(on_dropped=lambda reason: None))
    backend = sim.ZenohSimBackend(node)
    stamp = [1_000_000_000]

    def feed(n: int, wall_dt_s: float) -> None:
        for _ in range(n):
            msg = joints.joint_state_msg(np.zeros(7), np.zeros(7), stamp[0], 0, "panda0", gripper_width_m=0.04)
            backend._on_state(types.SimpleNamespace(message=msg, key="harvest/panda0/arm/joint_state"))
            stamp[0] += 10_000_000
            time.sleep(wall_dt_s)  # the stream's pacing

    primitive = types.SimpleNamespace(backend=backend, deadman_s=0.25, _halt=lambda: None)
    current_state = HarvestPrimitive.current_state.__get__(primitive)
    feed(40, 0.01)
    assert current_state().stamp_ns == stamp[0] - 10_000_000
    time.sleep(0.3)  # frozen
    feed(100, 0.0)  # the backlog
    assert backend._backlog.catching_up
    live = threading.Thread(target=feed, args=(30, 0.01))
    live.start()
    st = current_state()
    live.join()
    assert st.stamp_ns >= 1_000_000_000 + 140 * 10_000_000  # a live state, none of the backlog's 140
    # A backlog that never ends (states in bursts, faster than the robot clock runs) fails the command.
    stop = threading.Event()

    def bursts() -> None:
        while not stop.is_set():
            feed(20, 0.0)
            time.sleep(0.005)  # bursts 5 ms apart

    time.sleep(0.3)  # frozen longer than the deadman before the bursts
    burster = threading.Thread(target=bursts)
    burster.start()
    monkeypatch.setattr(primitive_mod, "BACKLOG_WAIT_S", 0.2)
    try:
        with pytest.raises(NoRobotState, match="backlog"):
            current_state()
    finally:
        stop.set()
        burster.join()
    # Silence after a burst: the newest state is live (a simulator resuming after a pause sends one, then more).
    time.sleep(0.3)  # silence longer than the deadman
    feed(1, 0.0)
    assert current_state().stamp_ns == stamp[0] - 10_000_000
