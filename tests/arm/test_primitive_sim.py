"""The primitive on real MuJoCo physics: the harvest_sim scene stepped in-process (InProcessSimBackend)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

pytest.importorskip("harvest_sim.scene")

from harvest_arm.backends.inprocess import InProcessSimBackend  # noqa: E402
from harvest_arm.config import ArmConfig  # noqa: E402
from harvest_arm.errors import EStopped, NoRobotState, WorkspaceViolation  # noqa: E402
from harvest_arm.primitive import PICK_STEPS, HarvestPrimitive  # noqa: E402


def _scene(seed: int, **kw):
    from harvest_sim.scene import HarvestScene

    return HarvestScene.from_seed(seed, **kw)


def _primitive(scene, kin, cfg: ArmConfig | None = None, **kw):
    cfg = cfg or ArmConfig()
    backend = InProcessSimBackend(scene, cfg.control_period_s)
    backend.connect()
    return HarvestPrimitive(cfg, backend, kinematics=kin, **kw), backend


def picking_point(fruit, approach_axis) -> np.ndarray:
    """What a perfect localiser reports: the visible surface point facing the robot (paper: the depth at the
    picking pixel), i.e. the centre moved back by the radius along the approach axis."""
    return fruit.position_base - fruit.radii_m[0] * approach_axis


def test_home_matches_the_simulator_home(kin):
    scene = _scene(0)
    prim, _ = _primitive(scene, kin)
    np.testing.assert_allclose(prim.home_q, scene.home_q, atol=1e-3)


def test_estop_stops_a_moving_arm_within_one_control_period(kin):
    scene = _scene(1)
    prim, backend = _primitive(scene, kin)
    q_goal = prim.home_q + np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    log = {}

    def on_period(be):
        if "t_trigger" not in log and scene.time_s > 0.6:
            log["t_trigger"] = scene.time_s
            log["speed_at_trigger"] = float(np.max(np.abs(scene.joint_state().velocity_rad_s)))
            prim.estop.trigger("test button")

    real_stop = backend.stop

    def stop(q_hold=None):
        log.setdefault("t_stop", scene.time_s)
        real_stop(q_hold)

    backend.on_period = on_period
    backend.stop = stop
    with pytest.raises(EStopped, match="test button"):
        prim.move_joints(q_goal)
    assert log["speed_at_trigger"] > 0.3  # it was really moving
    assert log["t_stop"] - log["t_trigger"] <= prim.dt + 1e-9  # halted within one control period
    q_stop = scene.joint_positions()
    scene.step(500)  # 1 s later: standing still, close to there
    assert float(np.max(np.abs(scene.joint_state().velocity_rad_s))) < 0.01
    assert float(np.max(np.abs(scene.joint_positions() - q_stop))) < 0.05
    assert float(np.max(np.abs(scene.joint_positions() - q_goal))) > 0.3
    with pytest.raises(EStopped):  # latched: no motion until reset
        prim.move_joints(prim.home_q)
    prim.estop.reset()
    prim.move_joints(prim.home_q)
    np.testing.assert_allclose(scene.joint_positions(), prim.home_q, atol=0.01)


def test_deadman_stops_the_robot_deadman_ms_after_the_states_stop(kin):
    class FreezingBackend(InProcessSimBackend):
        """The robot's state stream goes silent after 0.5 s of motion (a cut cable, a hung driver): a wait for a
        fresh state then blocks for its whole timeout, as on a real stream, before the deadman fires."""

        def __init__(self, *args) -> None:
            super().__init__(*args)
            self.frozen_at = self.stopped_at = None
            self.timeouts: list[float] = []

        def wait_state(self, newer_than_ns, timeout_s):
            self.timeouts.append(timeout_s)
            if self.scene.time_s > 0.5:
                if self.frozen_at is None:
                    self.frozen_at = time.monotonic()
                threading.Event().wait(timeout_s)  # nothing arrives
                raise NoRobotState(f"no fresh joint state within {timeout_s * 1000:.0f} ms (deadman)")
            return super().wait_state(newer_than_ns, timeout_s)

        def stop(self, q_hold=None):
            self.stopped_at = time.monotonic()
            super().stop(q_hold)

    scene = _scene(2)
    cfg = ArmConfig(deadman_ms=150.0)
    backend = FreezingBackend(scene, cfg.control_period_s)
    backend.connect()
    prim = HarvestPrimitive(cfg, backend, kinematics=kin)
    with pytest.raises(NoRobotState, match="150 ms"):
        prim.move_joints(prim.home_q + np.array([0.8, 0, 0, 0, 0, 0, 0]))
    assert set(backend.timeouts) == {0.15}  # every wait for a state is bounded by the deadman
    assert backend.stops == 1
    # stopped once the deadman expired, and promptly after it (not at the end of the trajectory)
    assert 0.15 <= backend.stopped_at - backend.frozen_at < 0.15 + 0.25
    scene.step(500)  # 1 s later: the hold holds
    assert float(np.max(np.abs(scene.joint_state().velocity_rad_s))) < 0.01


def test_out_of_workspace_target_never_moves_the_arm(kin):
    scene = _scene(3)
    prim, backend = _primitive(scene, kin)
    with pytest.raises(WorkspaceViolation, match="target"):
        prim.pick([1.5, 0.0, 0.5])
    assert backend.sent == []


@pytest.mark.slow
def test_closed_loop_pick_from_ground_truth_succeeds_in_at_least_9_of_10_seeds(kin):
    successes, failures = 0, []
    for seed in range(10):
        scene = _scene(100 + seed, occlusion_levels=["zero"])
        prim, backend = _primitive(scene, kin)
        fruit = scene.ground_truth(include_masks=False).fruits[0]
        try:
            report = prim.pick(picking_point(fruit, prim.approach_axis))
        except Exception as exc:  # noqa: BLE001 - counted as a failed seed, with its reason
            failures.append((seed, f"{type(exc).__name__}: {exc}"))
            continue
        scene.step(250)  # let the fruit settle in the basket
        gt = scene.ground_truth(include_masks=False).fruits[0]
        if not gt.attached and gt.in_basket:
            successes += 1
            assert [s.step for s in report.steps] == list(PICK_STEPS)
            assert report.cycle_time_s > 0
        else:
            failures.append((seed, f"attached={gt.attached} in_basket={gt.in_basket}"))
        scene.close()
    assert successes >= 9, failures


def test_a_beat_goes_out_before_each_command_so_a_resumed_arm_is_not_refused(kin):
    """The frozen-commander test failed 1 in ~10 full-suite runs: after SIGCONT the arm's first trajectory (HOME)
    reached the simulator before the service loop's first beat, the robot side's watchdog (tripped during the
    freeze) dropped it, and the arm saw a tracking error. The primitive now beats right before every command."""
    from harvest_core.heartbeat import HeartbeatSender, HeartbeatWatchdog

    class WatchedBackend(InProcessSimBackend):
        """The robot side's rule: while the watchdog is tripped, commands are dropped (harvest_sim.service)."""

        def __init__(self, *args) -> None:
            super().__init__(*args)
            self.watchdog = HeartbeatWatchdog("arm", 0.5, clock=lambda: self.scene.time_s)
            self.dropped = 0

        def send_trajectory(self, trajectory):
            if self.watchdog.tripped:
                self.dropped += 1
                return
            super().send_trajectory(trajectory)

    def frozen_backend():
        scene = _scene(3)
        backend = WatchedBackend(scene, ArmConfig().control_period_s)
        backend.connect()
        backend.watchdog.beat()
        scene.step(600)  # 1.2 s without a beat: the freeze
        assert backend.watchdog.check() is not None and backend.watchdog.tripped
        return backend

    q_goal = lambda prim: prim.home_q + np.array([0.3, 0, 0, 0, 0, 0, 0])  # noqa: E731
    backend = frozen_backend()
    prim = HarvestPrimitive(ArmConfig(), backend, kinematics=kin)
    with pytest.raises(Exception, match="tracking error"):  # without a beat first: dropped, the robot stays
        prim.move_joints(q_goal(prim))
    assert backend.dropped == 1
    backend = frozen_backend()
    sender = HeartbeatSender("arm", "r", 0.05)
    sender.add_listener(backend.watchdog.beat)
    prim = HarvestPrimitive(ArmConfig(), backend, kinematics=kin)
    prim.before_command = lambda: sender.beat(force=True)  # as harvest_arm.service wires it
    prim.move_joints(q_goal(prim))
    assert backend.dropped == 0 and sender.seq == 2  # one beat sent (the counter starts at 1)
    np.testing.assert_allclose(backend.read_state().q, q_goal(prim), atol=ArmConfig().goal_tolerance_rad)
