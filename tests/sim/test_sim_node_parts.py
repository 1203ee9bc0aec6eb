"""The simulator's pure parts without Zenoh or MuJoCo: the command gate (trajectory and gripper checks), the frame
scheduler and the request server, each on a stand-in runtime."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import numpy as np
import pytest

from harvest.v1 import joint_pb2, sim_pb2
from harvest_core.errors import QueryRefused
from harvest_core.joints import hold_msg, trajectory_msg
from harvest_core.robot import HOME_SEED_RAD
from harvest_core.stats import StreamCounters
from harvest_sim.command_gate import CommandGate
from harvest_sim.frame_scheduler import FrameScheduler
from harvest_sim.request_server import RequestServer
from harvest_sim.scene import GroundTruthSample
from tests.helpers import wait_until

HOME = np.array(HOME_SEED_RAD)
NOW_S = 10.0
NOW_NS = int(NOW_S * 1e9)


class FakeScene:
    def __init__(self) -> None:
        self.time_s = NOW_S
        self.q = HOME.copy()
        self.running = False
        self.targets: list[np.ndarray] = []
        self.played: list[tuple[object, float | None]] = []
        self.gripper: tuple[float, float, float] | None = None
        self.seed: int | None = None

    def joint_state(self):
        return SimpleNamespace(position_rad=self.q.copy())

    def set_joint_targets(self, q) -> None:
        self.targets.append(np.asarray(q))

    def set_trajectory(self, traj, start_s) -> None:
        self.played.append((traj, start_s))

    def trajectory_running(self) -> bool:
        return self.running

    def set_gripper(self, width_m, speed_m_s, force_n) -> None:
        if width_m < 0:
            raise ValueError("negative width")
        self.gripper = (width_m, speed_m_s, force_n)

    def ground_truth(self, include_masks: bool) -> GroundTruthSample:
        return GroundTruthSample(stamp_ns=0, t_base_camera=np.eye(4), fruits=[], gripper_width_m=0.04)


class FakeRuntime:
    def __init__(self) -> None:
        self.scene = FakeScene()
        self.time_offset_ns = 0
        self.frame_seq = 3
        self.resets: list[tuple[int, list]] = []
        self.fail_seed: int | None = None

    def stamp_ns(self) -> int:
        return self.time_offset_ns + int(self.scene.time_s * 1e9)

    def reset(self, seed: int, levels: list) -> dict[int, float]:
        self.resets.append((seed, levels))
        if seed == self.fail_seed:
            raise ValueError("no such tree")
        self.scene = FakeScene()
        return {0: 0.25}


def _gate(rt=None):
    rt = rt or FakeRuntime()
    return CommandGate(rt, "r", clock_tolerance_s=0.2, max_command_delay_s=0.5, step_s=0.01), rt


def _counters() -> StreamCounters:
    return StreamCounters("harvest/r/sim/test")


def _move(stamp_ns: int = NOW_NS, robot: str = "r", dq: float = 0.2, duration_s: float = 2.0):
    t = np.linspace(0.01, duration_s, 200)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration_s)
    q = HOME + np.outer(s * dq, np.r_[1.0, np.zeros(6)])
    v = np.outer(0.5 * np.pi / duration_s * np.sin(np.pi * t / duration_s) * dq, np.r_[1.0, np.zeros(6)])
    return trajectory_msg(t, q, v, robot, stamp_ns, 0, trajectory_id=7)


def _grip(stamp_ns: int = NOW_NS, robot: str = "r", width_m: float = 0.02):
    g = joint_pb2.GripperCommand(width_m=width_m, speed_m_s=0.1, force_n=20.0, command_id=3)
    g.header.stamp_ns, g.header.robot_id = stamp_ns, robot
    return g


# ---- the command gate ------------------------------------------------------------------------------------------
def test_a_fresh_trajectory_in_the_limits_is_played_from_its_stamp():
    gate, rt = _gate()
    c = _counters()
    gate.trajectory(_move(), c)
    assert c.processed == 1 and len(rt.scene.played) == 1
    assert rt.scene.played[0][1] == pytest.approx(NOW_S)


@pytest.mark.parametrize(
    ("stamp_ns", "robot", "reason"),
    [
        (NOW_NS, "other", "wrong_robot"),
        (0, "r", "unstamped"),
        (NOW_NS + 1_000_000_000, "r", "future_stamp"),
        (NOW_NS - 2_000_000_000, "r", "stale_command"),
    ],
)
def test_trajectory_and_gripper_headers_are_checked_alike(stamp_ns, robot, reason):
    gate, rt = _gate()
    tc, gc = _counters(), _counters()
    gate.trajectory(_move(stamp_ns, robot), tc)
    gate.gripper(_grip(stamp_ns, robot), gc)
    assert tc.drop_reasons == {reason: 1} and gc.drop_reasons == {reason: 1}
    assert rt.scene.played == [] and rt.scene.gripper is None and rt.scene.targets == []


def test_nothing_runs_while_the_commander_is_lost():
    gate, rt = _gate()
    tc, gc = _counters(), _counters()
    gate.trajectory(_move(), tc, commander_lost=True)
    gate.trajectory(joint_pb2.JointTrajectory(), tc, commander_lost=True)  # not even parsed
    gate.gripper(_grip(), gc, commander_lost=True)
    assert tc.drop_reasons == {"commander_lost": 2} and gc.drop_reasons == {"commander_lost": 1}
    assert rt.scene.played == [] and rt.scene.gripper is None


def test_a_stale_hold_holds_where_the_robot_is():
    gate, rt = _gate()
    rt.scene.q = HOME + 0.4  # the robot moved on since the hold's state
    c = _counters()
    gate.trajectory(hold_msg(HOME, "r", NOW_NS - 2_000_000_000, 0, 9), c)
    assert c.drop_reasons == {"hold_here": 1} and rt.scene.played == []
    assert np.allclose(rt.scene.targets[-1], HOME + 0.4)


def test_a_hold_far_from_the_robot_is_refused_and_the_robot_held_where_it_is():
    gate, rt = _gate()
    c = _counters()
    gate.trajectory(hold_msg(HOME + 1.0, "r", NOW_NS, 0, 9), c)
    assert c.drop_reasons == {"bad_trajectory": 1} and np.allclose(rt.scene.targets[-1], HOME)


def test_a_motion_outside_the_limits_is_a_bad_trajectory():
    gate, rt = _gate()
    c = _counters()
    gate.trajectory(_move(dq=3.0, duration_s=0.2), c)
    gate.trajectory(joint_pb2.JointTrajectory(names=["nope"]), c)  # does not parse
    assert c.drop_reasons == {"bad_trajectory": 2} and rt.scene.played == []


def test_a_late_trajectory_that_would_jump_starts_on_receipt():
    gate, rt = _gate()
    c = _counters()
    gate.trajectory(_move(NOW_NS - 400_000_000, dq=1.0, duration_s=1.0), c)  # 0.4 s into a fast curve
    assert c.processed == 1 and rt.scene.played[0][1] is None
    assert gate.info["trajectories_started_on_receipt"] == "1"


def test_the_gripper_moves_only_between_motions():
    gate, rt = _gate()
    c = _counters()
    rt.scene.running = True
    gate.gripper(_grip(), c)
    assert c.drop_reasons == {"during_trajectory": 1} and rt.scene.gripper is None
    rt.scene.running = False
    gate.gripper(_grip(width_m=-1.0), c)
    gate.gripper(_grip(), c)
    assert c.drop_reasons == {"during_trajectory": 1, "bad_gripper_command": 1}
    assert c.processed == 1 and rt.scene.gripper == (0.02, pytest.approx(0.1), 20.0)


# ---- the frame scheduler ---------------------------------------------------------------------------------------
class FakeRenderer:
    def __init__(self) -> None:
        self.busy = False
        self.accept = True
        self.taken: list[object] = []
        self.waited = 0

    def wait_idle(self) -> None:
        self.waited += 1
        self.busy = False

    def submit(self, capture) -> bool:
        if self.accept:
            self.taken.append(capture)
        return self.accept


def test_frames_are_due_once_per_period_of_sim_time():
    sched, r = FrameScheduler(10.0), FakeRenderer()
    taken = [t for t in np.arange(0.0, 1.0, 0.01) if sched.offer(float(t), r, lambda t=t: t) is not None]
    assert len(taken) == 10 and taken[0] == 0.0 and np.allclose(np.diff(taken), 0.1, atol=0.011)


def test_a_busy_renderer_makes_the_frame_late_not_skipped_and_late_frames_do_not_pile_up():
    sched, r = FrameScheduler(10.0), FakeRenderer()
    calls: list[float] = []
    r.busy = True
    assert sched.offer(0.0, r, lambda: calls.append(0.0)) is None and calls == []  # no capture taken
    r.busy = False
    assert sched.offer(0.25, r, lambda: "late") == "late"
    # due one period after the last due time, but at least half a period after this late capture
    assert sched.next_s == pytest.approx(0.3)
    r.accept = False
    assert sched.offer(0.3, r, lambda: "refused") is None and sched.due(0.3)


def test_unpaced_the_scheduler_waits_for_the_renderer():
    sched, r = FrameScheduler(10.0, wait_for_renderer=True), FakeRenderer()
    r.busy = True
    assert sched.offer(0.0, r, lambda: "frame") == "frame" and r.waited == 1
    sched.restart(5.0)
    assert sched.due(5.0) and not sched.due(4.9)


# ---- the request server ----------------------------------------------------------------------------------------
class Querier:
    """A query from another thread (as Zenoh's), answered when the sim thread serves it."""

    def __init__(self, handler, req) -> None:
        self.reply = self.error = None
        self.thread = threading.Thread(target=self._ask, args=(handler, req), daemon=True)
        self.thread.start()

    def _ask(self, handler, req) -> None:
        try:
            self.reply = handler(req)
        except Exception as exc:
            self.error = exc

    def done(self) -> bool:
        self.thread.join(timeout=10)
        return not self.thread.is_alive()


def _serve(server, handler, req):
    q = Querier(handler, req)
    wait_until(lambda: not server._requests.empty() or not q.thread.is_alive(), 10, "the request queued")
    served = server.serve_pending()
    assert q.done()
    return q, served


def test_ground_truth_is_answered_on_the_sim_thread_with_the_last_frame_seq():
    rt = FakeRuntime()
    server = RequestServer(rt, "r", default_seed=0, timeout_s=5.0)
    q, served = _serve(server, server.ground_truth, sim_pb2.GroundTruthRequest(include_masks=False))
    assert q.error is None and q.reply.frame_seq == 2 and q.reply.header.stamp_ns == NOW_NS
    assert served == 0  # not a pause by design
    q, served = _serve(server, server.ground_truth, sim_pb2.GroundTruthRequest(include_masks=True))
    assert served == 1


def test_a_reset_rebuilds_the_scene_and_runs_the_after_reset_hook_before_replying():
    rt, after = FakeRuntime(), []
    server = RequestServer(rt, "r", default_seed=0, timeout_s=5.0, after_reset=lambda: after.append(rt.scene))
    req = sim_pb2.SimResetRequest(seed=4, requested_by="test", fruit_occlusion=[sim_pb2.OCCLUSION_HIGH, 0])
    q, served = _serve(server, server.reset, req)
    assert q.error is None and q.reply.ok and served == 1
    assert rt.resets == [(4, ["high", 0])] and after == [rt.scene]


def test_resets_are_refused_when_empty_or_while_a_trajectory_runs():
    rt, after = FakeRuntime(), []
    server = RequestServer(rt, "r", default_seed=0, timeout_s=5.0, after_reset=lambda: after.append(1))
    with pytest.raises(QueryRefused) as err:
        server.reset(sim_pb2.SimResetRequest(seed=1))
    assert err.value.reason == "empty_request"
    rt.scene.running = True
    q, _ = _serve(server, server.reset, sim_pb2.SimResetRequest(seed=1, requested_by="test"))
    assert isinstance(q.error, QueryRefused) and q.error.reason == "trajectory_running"
    assert rt.resets == [] and after == []


def test_a_failed_reset_rebuilds_the_configured_scene_and_says_why():
    rt, after = FakeRuntime(), []
    rt.fail_seed = 13
    server = RequestServer(rt, "r", default_seed=2, timeout_s=5.0, after_reset=lambda: after.append(1))
    q, _ = _serve(server, server.reset, sim_pb2.SimResetRequest(seed=13, requested_by="test"))
    assert q.error is None and not q.reply.ok and "no such tree" in q.reply.detail
    assert rt.resets == [(13, []), (2, [])] and after == [1]


def test_a_query_waits_at_most_its_timeout():
    rt = FakeRuntime()
    server = RequestServer(rt, "r", default_seed=0, timeout_s=0.05)
    with pytest.raises(TimeoutError):
        server.ground_truth(sim_pb2.GroundTruthRequest())
    assert server.serve_pending() == 0  # answered late, to no one: the sim thread goes on
