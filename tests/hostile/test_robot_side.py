"""The robot side under attack (issue 31, attacks 1 and 7, and the empty reset of 8), against the real services in
their own processes: a step at t = 0, a gripper command and a reset during a trajectory, an empty reset, junk and a
second identity on ``heartbeat/arm``. Measured figures are logged (``-o log_cli=true``) and recorded in
docs/fault-table.md.

The heartbeat attacks freeze and kill an arm: they run on a small stack of their own (router, sim, arm), so the
package's stack stays as the other attacks expect it.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest
import zenoh

from harvest.v1 import health_pb2, joint_pb2, sim_pb2
from harvest_core import joints
from harvest_core.keys import SIM_RESET, alive_key, queryable_key, stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, encoding_for
from harvest_core.session import COMMAND_RATE_LIMIT_HZ, ZenohSettings, open_session
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import free_port, query_health, stop_processes, wait_alive, wait_until

from .conftest import ROBOT, from_the_simulator

pytestmark = pytest.mark.integration
log = logging.getLogger(__name__)
J1 = np.r_[1.0, np.zeros(6)]


def _put(session, key: str, msg) -> None:
    session.put(
        key, msg.SerializeToString(), encoding=encoding_for(type(msg)), congestion_control=zenoh.CongestionControl.BLOCK
    )


def _drops(stack, key: str, service: str = "sim") -> dict[str, int]:
    return dict(stack.counters(service, key).drop_reasons)


def _more(now: dict[str, int], before: dict[str, int], reason: str, n: int = 1) -> bool:
    return now.get(reason, 0) >= before.get(reason, 0) + n


def _positions(states: TypedSubscriber, seconds: float, robot: str = ROBOT) -> list[tuple[float, np.ndarray]]:
    """(arrival, position) of every simulator joint state for ``seconds``."""
    out = []
    deadline = time.monotonic() + seconds
    while (left := deadline - time.monotonic()) > 0:
        item = states.recv(timeout=left)
        if item is None:
            continue
        if robot == ROBOT:
            st = from_the_simulator(item.message)
        else:
            st = joints.parse_joint_state(item.message) if item.message.header.robot_id == robot else None
        if st is not None:
            out.append((time.monotonic(), st.position_rad))
    return out


def test_a_step_at_time_zero_is_refused_and_the_robot_does_not_move(stack):
    """The attack: a correctly stamped JointTrajectory with one point, or a first point, at time_from_start = 0,
    1 rad away on joint 1, zero velocities. The simulator played it: joint 1 moved 0.99 rad at 3.5x its velocity
    limit (the check skipped the step from where the robot is to point 0)."""
    key = stream("joint_trajectory").key(ROBOT)
    before = _drops(stack, key)
    q, _, stamp = stack.robot_state()
    away = q + J1
    one = joints.hold_msg(away, ROBOT, stamp, 0, 3101)
    first = joints.trajectory_msg([0.0, 1.0], [away, away], None, ROBOT, stamp, 1, 3102)
    stack.states.recv(timeout=0.0)
    _put(stack.session, key, one)
    _put(stack.session, key, first)
    wait_until(lambda: _more(_drops(stack, key), before, "bad_trajectory", 2), 10.0, "both refused as bad_trajectory")
    seen = _positions(stack.states, 1.5)
    moved = max(float(np.max(np.abs(p - q))) for _, p in seen)
    log.info("t=0 step of 1 rad: refused, the robot moved %.1f mrad", 1e3 * moved)
    assert moved < 5e-3, f"the robot moved {moved:.3f} rad"
    assert "first step" in stack.log_tail("sim", 20000)


def _out_and_back(stack, amplitude: float = 0.1, out_s: float = 3.0) -> tuple[np.ndarray, float]:
    """A slow trajectory from where the robot is, out on joint 1 and back (the robot ends where it stood)."""
    q, _, stamp = stack.robot_state()
    traj = joints.trajectory_msg(
        [out_s, 2 * out_s], [q + amplitude * J1, q], None, ROBOT, stamp, 0, int(time.time()) % 100000
    )
    _put(stack.session, stream("joint_trajectory").key(ROBOT), traj)
    return q, time.monotonic() + 2 * out_s


def test_a_gripper_command_and_a_reset_during_a_trajectory_are_refused(stack):
    """The attacks: a gripper close 0.5 s into the approach was executed (the fruit knocked off); 10 sim/reset
    queries during the approach were all accepted (the robot teleported 2.1 rad between two joint states)."""
    gk, rk = stream("gripper_command").key(ROBOT), queryable_key(ROBOT, SIM_RESET)
    before_g, before_r = _drops(stack, gk), _drops(stack, rk)
    _, width0, _ = stack.robot_state()
    q0, ends = _out_and_back(stack)
    wait_until(lambda: float(np.max(np.abs(stack.robot_state()[0] - q0))) > 0.01, 10.0, "the trajectory under way")
    _, _, stamp = stack.robot_state()
    close = joint_pb2.GripperCommand(width_m=0.0, speed_m_s=0.1, force_n=40.0, command_id=3103)
    close.header.robot_id, close.header.stamp_ns = ROBOT, stamp
    _put(stack.session, gk, close)
    request = sim_pb2.SimResetRequest(seed=3, fruit_occlusion=[sim_pb2.OCCLUSION_ZERO], requested_by="attacker")
    errors = []
    for _ in range(10):  # paced: this stack's router limits each client's resets (--command-rate-limit)
        replies = stack.session.get(
            rk, payload=request.SerializeToString(), encoding=encoding_for(sim_pb2.SimResetRequest), timeout=5.0
        )
        r = replies.recv()  # the first reply: the router's limit may hold back the query's end (a timeout later)
        assert r.ok is None, "a reset during the trajectory was accepted"
        errors.append(r.err.payload.to_string())
        time.sleep(max(0.02, 4.0 / COMMAND_RATE_LIMIT_HZ))  # under the router's command rate limit
    refusals = [e for e in errors if "a trajectory is running" in e]
    assert len(refusals) >= 8, errors  # a paced query may still meet the router's limit (a "Timeout" reply)
    wait_until(lambda: _more(_drops(stack, gk), before_g, "during_trajectory"), 10.0, "the gripper command refused")
    assert _more(_drops(stack, rk), before_r, "trajectory_running", len(refusals))
    seen = _positions(stack.states, ends + 0.5 - time.monotonic())  # to the end of the trajectory
    jumps = [float(np.max(np.abs(b - a))) for (_, a), (_, b) in zip(seen, seen[1:], strict=False)]
    log.info("gripper close and 10 resets during a trajectory: refused; largest step between states %.1f mrad",
             1e3 * max(jumps))  # fmt: skip
    assert max(jumps) < 0.02, f"the robot jumped {max(jumps):.3f} rad between two joint states"
    _, width, _ = stack.robot_state()
    assert abs(width - width0) < 1e-3


def test_an_empty_reset_is_refused(stack):
    """The attack: an empty sim/reset query reset the scene."""
    rk = queryable_key(ROBOT, SIM_RESET)
    before = _drops(stack, rk)
    for payload in (b"", sim_pb2.SimResetRequest(seed=3).SerializeToString()):  # empty, and no requested_by
        replies = list(stack.session.get(rk, payload=payload, timeout=10.0))
        assert len(replies) == 1 and replies[0].err is not None, "an empty reset was accepted"
        assert "requested_by" in replies[0].err.payload.to_string()
    assert _more(_drops(stack, rk), before, "empty_request", 2)


def test_stale_and_future_gripper_commands_are_refused(stack):
    """Commands are fresh or refused (issue 31, deliverable 4): a GripperCommand stamped 5 s before the robot
    clock, or 1 s ahead of it, closes nothing."""
    gk = stream("gripper_command").key(ROBOT)
    before = _drops(stack, gk)
    _, width0, now = stack.robot_state()
    for stamp in (max(1, now - 5_000_000_000), now + 1_000_000_000):
        close = joint_pb2.GripperCommand(width_m=0.0, speed_m_s=0.1, force_n=40.0, command_id=3104)
        close.header.robot_id, close.header.stamp_ns = ROBOT, stamp
        _put(stack.session, gk, close)
    wait_until(
        lambda: (d := _drops(stack, gk)) and _more(d, before, "stale_command") and _more(d, before, "future_stamp"),
        10.0,
        "both refused",
    )
    _positions(stack.states, 0.5)
    assert abs(stack.robot_state()[1] - width0) < 1e-3


# ---- the watchdog: on a stack of its own -------------------------------------------------------------------
WD_ROBOT = "wdattack"


class SmallStack:
    def __init__(self, tmp_path) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.router = open_session(ZenohSettings(mode="router", connect=[], listen=[self.endpoint]))
        self.session = open_session(ZenohSettings(connect=[self.endpoint]))
        self.logs = {n: tmp_path / f"{n}.log" for n in ("sim", "arm")}
        self.procs: dict[str, subprocess.Popen] = {}
        common = ["--robot", WD_ROBOT, "--connect", self.endpoint]
        args = {
            "sim": ["sim", "--set", "n_fruits=1", "--frame-rate", "0.2", "--set", "truth_stream=false"],
            "arm": ["arm"],
        }
        for name in ("sim", "arm"):
            with open(self.logs[name], "w") as out:
                self.procs[name] = subprocess.Popen(
                    [HARVEST, "run", *args[name], *common], env=subprocess_env(), stdout=out, stderr=out, text=True
                )
            wait_alive(self.session, WD_ROBOT, name, timeout=120.0, proc=self.procs[name])
        js = stream("joint_state")
        self.states = TypedSubscriber(self.session, js.key(WD_ROBOT), joint_pb2.JointState, js.delivery)
        tk = stream("joint_trajectory")
        self.traj = TypedPublisher(self.session, tk.key(WD_ROBOT), tk.message, tk.delivery)

    def state(self) -> tuple[np.ndarray, int]:
        seen = []
        while not seen:
            item = wait_until(lambda: self.states.recv(timeout=0.5), 10.0, "a joint state")
            while (newer := self.states.recv(timeout=0.0)) is not None:
                item = newer
            if item.message.header.robot_id == WD_ROBOT:
                st = joints.parse_joint_state(item.message)
                seen.append((st.position_rad, st.stamp_ns))
        return seen[-1]

    def sim_info(self) -> dict[str, str]:
        h = query_health(self.session, WD_ROBOT, "sim", timeout=5.0)
        assert h is not None
        return dict(h.info)

    def sim_health(self) -> health_pb2.Health:
        h = query_health(self.session, WD_ROBOT, "sim", timeout=5.0)
        assert h is not None
        return h

    def move(self, amplitude: float = 0.6, seconds: float = 4.0) -> np.ndarray:
        """A slow move of joint 1 (peak 0.23 rad/s) from where the robot is."""
        q, stamp = self.state()
        self.traj.put(joints.trajectory_msg([seconds], [q + amplitude * J1], None, WD_ROBOT, stamp, 0, 1))
        wait_until(lambda: abs(self.state()[0][0] - q[0]) > 0.02, 10.0, "the robot under way")
        return q

    def still_after(self, since_s: float, what: str) -> tuple[float, np.ndarray]:
        """Wait until the robot stands still (two states 0.3 s apart within 1 mrad); (seconds, position)."""
        t0 = time.monotonic()
        last = self.state()[0]
        while True:
            time.sleep(0.3)  # sampling the motion, not synchronising: the wait ends on a condition
            q = self.state()[0]
            if float(np.max(np.abs(q - last))) < 1e-3:
                return time.monotonic() - since_s, q
            last = q
            assert time.monotonic() - t0 < 10.0, f"the robot did not stop after {what}"

    def close(self) -> None:
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    os.kill(p.pid, signal.SIGCONT)
                except ProcessLookupError:
                    pass
        stop_processes(self.procs.values())
        self.states.close()
        self.traj.close()
        self.session.close()
        self.router.close()


class FakeBeats:
    """Beats on heartbeat/arm from another session, at 50 Hz: junk without an identity, or a full second arm
    (its own session id and counter, and a liveliness token alive/arm)."""

    def __init__(self, endpoint: str, identity: bool) -> None:
        self.session = open_session(ZenohSettings(connect=[endpoint]))
        self.token = self.session.liveliness().declare_token(alive_key(WD_ROBOT, "arm")) if identity else None
        self.identity = str(self.session.info.zid()) if identity else ""
        self.key = stream("heartbeat").key(WD_ROBOT, "arm")
        self.stop = threading.Event()
        self.sent = 0
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        seq = 0
        while not self.stop.wait(0.02):
            seq += 1
            msg = health_pb2.Heartbeat(service="arm", period_s=0.05, session_id=self.identity)
            msg.header.robot_id, msg.header.seq, msg.header.stamp_ns = WD_ROBOT, seq, time.time_ns()
            payloads = [msg.SerializeToString()] if self.identity else [msg.SerializeToString(), b"", b"\x08\x01"]
            for p in payloads:
                self.session.put(self.key, p, encoding=encoding_for(health_pb2.Heartbeat))
                self.sent += 1

    def close(self) -> None:
        self.stop.set()
        self.thread.join()
        if self.token is not None:
            self.token.undeclare()
        self.session.close()


@pytest.fixture
def small_stack(tmp_path):
    s = SmallStack(tmp_path)
    try:
        yield s
    finally:
        s.close()


def test_junk_and_a_second_identity_on_the_heartbeat_neither_feed_nor_blind_the_watchdog(small_stack):
    """The attacks: any parseable junk on heartbeat/arm kept the robot-side watchdog fed; a second client that
    declared alive/arm and beat heartbeat/arm blinded it: after the real arm was SIGKILLed the robot went on
    585 mrad. Now junk feeds nothing (a frozen arm stops the robot within the watchdog period), and a second
    identity stops the robot at once; killing the real arm then moves nothing."""
    s = small_stack
    hb_key = stream("heartbeat").key(WD_ROBOT, "arm")

    def hb_stats() -> health_pb2.StreamStats:
        return next((st for st in s.sim_health().streams if st.key == hb_key), health_pb2.StreamStats())

    wait_until(lambda: hb_stats().processed > 5, 30.0, "the sim's watchdog fed by the real arm")

    # 1. junk beats while the real arm is frozen (SIGSTOP: its liveliness token stays, its beats stop)
    junk = FakeBeats(s.endpoint, identity=False)
    try:
        stops0 = int(s.sim_info().get("stops_on_lost_commander", "0"))
        q0 = s.move()
        os.kill(s.procs["arm"].pid, signal.SIGSTOP)
        frozen_at = time.monotonic()
        q_frozen = s.state()[0]
        stop_s, q_stop = s.still_after(frozen_at, "the arm froze")
        info = s.sim_info()
        assert int(info.get("stops_on_lost_commander", "0")) > stops0, info
        assert "no heartbeat from arm" in info.get("last_stop_reason", ""), info
        travel = abs(q_stop[0] - q_frozen[0])
        log.info("junk beats (%d sent), arm frozen: %s; the robot still %.2f s later (0.3 s sampling), %.0f mrad on "
                 "(goal 600 mrad)", junk.sent, info["last_stop_reason"], stop_s, 1e3 * travel)  # fmt: skip
        assert abs(q_stop[0] - q0[0]) < 0.5 and travel < 0.25
        drops = dict(hb_stats().drop_reasons)
        assert drops.get("no_identity", 0) > 10 and drops.get("wrong_robot", 0) > 10, drops
    finally:
        junk.close()
        os.kill(s.procs["arm"].pid, signal.SIGCONT)

    # the real arm beats again: the watchdog follows it (a trajectory is taken again)
    tk = stream("joint_trajectory").key(WD_ROBOT)

    def processed() -> int:
        return next((st.processed for st in s.sim_health().streams if st.key == tk), 0)

    def taken() -> bool:
        n = processed()
        q, stamp = s.state()
        s.traj.put(joints.hold_msg(q, WD_ROBOT, stamp, 0, 2))
        return _try(lambda: wait_until(lambda: processed() > n, 2.0, "the hold taken"))

    wait_until(taken, 30.0, "the watchdog fed by the real arm again")

    # 2. a second arm beats with its own identity (and declares alive/arm) while the robot moves; then the real
    # arm is killed
    q0 = s.move()
    fake = FakeBeats(s.endpoint, identity=True)
    try:
        started = time.monotonic()
        stop_s, q_stop = s.still_after(started, "the second identity beat")
        h = s.sim_health()
        log.info("second identity: sim %s (%s), last_stop_reason %s", health_pb2.HealthState.Name(h.state), h.detail,
                 h.info["last_stop_reason"])  # fmt: skip
        assert h.state == health_pb2.HEALTH_DEGRADED and "heartbeat conflict" in h.detail, (h.state, h.detail)
        s.procs["arm"].kill()
        killed_at = time.monotonic()
        s.procs["arm"].wait(timeout=10)
        seen = []
        while time.monotonic() - killed_at < 2.0:  # the fake beats on
            seen.append(s.state()[0])
        after_kill = max(float(np.max(np.abs(q - q_stop))) for q in seen)
        log.info("a second identity beat (%d beats): the robot stopped %.2f s later at %.0f mrad of 600; "
                 "after SIGKILL of the real arm it moved %.1f mrad in 2 s", fake.sent, stop_s,
                 1e3 * abs(q_stop[0] - q0[0]), 1e3 * after_kill)  # fmt: skip
        assert after_kill < 3e-3 and abs(q_stop[0] - q0[0]) < 0.5
        assert dict(hb_stats().drop_reasons).get("second_identity", 0) >= 1
    finally:
        fake.close()


def _try(fn) -> bool:
    try:
        return bool(fn())
    except AssertionError:
        return False
