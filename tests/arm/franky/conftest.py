"""franky-sim (a MuJoCo FR3 serving libfranka's network protocol, test-only: requirements/dev.txt) as its own
process on a loopback address, and the arm service (``backend = "franka"``, the real pinned pylibfranka) driving
it over that protocol, behind a Zenoh router in the test process."""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from harvest.v1 import arm_pb2, joint_pb2
from harvest_core.keys import stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import query_health, wait_alive, wait_matching, wait_until

ROBOT = "franky"
FINAL_KINDS = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)
# franky-sim serves libfranka's robot (TCP 1337 / UDP) and gripper (1338) ports on one address.
PORTS = (1337, 1338)


def _requirements() -> None:
    pytest.importorskip("franky_sim", reason="franky-sim is installed by the test setup (requirements/dev.txt)")
    pytest.importorskip("pylibfranka", reason="the arm's [franka] extra")


def _free_loopback() -> str:
    """A 127.x.y.z address whose robot and gripper ports are free: parallel runs never share a simulator."""
    for _ in range(50):
        host = f"127.{random.randint(64, 250)}.{random.randint(1, 250)}.{random.randint(1, 250)}"
        try:
            for port in PORTS:
                with socket.socket() as s:
                    s.bind((host, port))
        except OSError:
            continue
        return host
    raise RuntimeError("no free loopback address for franky-sim")


@dataclass
class FrankySim:
    host: str
    proc: subprocess.Popen
    log: Path

    def signal(self, sig: int) -> None:
        os.kill(self.proc.pid, sig)


def stop_pid(proc: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """Stop a process we started, by its PID: SIGCONT (it may be frozen), SIGINT, then SIGKILL."""
    if proc.poll() is not None:
        return
    os.kill(proc.pid, signal.SIGCONT)
    os.kill(proc.pid, signal.SIGINT)
    try:
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=timeout_s)


@pytest.fixture
def franky(tmp_path):
    """``python -m franky_sim.run_server -s mujoco`` on a free loopback address, ready for a client."""
    _requirements()
    host = _free_loopback()
    log = tmp_path / "franky-sim.log"
    with open(log, "w") as out:
        proc = subprocess.Popen(
            [sys.executable, "-m", "franky_sim.run_server", "-s", "mujoco", "--hostname", host],
            stdout=out,
            stderr=subprocess.STDOUT,
            env=subprocess_env(),
        )
    try:
        wait_until(lambda: "Connect to the server" in log.read_text(), 90.0, "franky-sim listening", proc=proc)
        yield FrankySim(host, proc, log)
    finally:
        stop_pid(proc)


@dataclass
class Arm:
    """The arm service on the franka backend, and the test's Zenoh handles to it."""

    proc: subprocess.Popen
    log: Path
    session: object
    commands: TypedPublisher
    estops: TypedPublisher
    resets: TypedPublisher
    results: TypedSubscriber
    states: TypedSubscriber
    next_id: int = 1

    def command(self, kind: int, channel: TypedPublisher | None = None, **fields) -> int:
        """Send an ArmCommand stamped now (the arm refuses unstamped, stale or future commands)."""
        cid, self.next_id = self.next_id, self.next_id + 1
        cmd = arm_pb2.ArmCommand(command_id=cid, type=kind, **fields)
        cmd.header.robot_id, cmd.header.stamp_ns = ROBOT, time.time_ns()
        (channel or self.commands).put(cmd)
        return cid

    def harvest(self, point_base_m) -> int:
        target = arm_pb2.ArmCommand().target
        target.point_base_m.x, target.point_base_m.y, target.point_base_m.z = map(float, point_base_m)
        return self.command(
            arm_pb2.ARM_COMMAND_HARVEST, target=target, target_stamp_ns=time.time_ns(), target_ttl_ns=int(600e9)
        )

    def wait_result(self, cid: int, timeout: float = 120.0, kinds=FINAL_KINDS) -> arm_pb2.ArmResult:
        seen: list[str] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"the arm exited: {self.log_tail()}"
            item = self.results.recv(timeout=0.5)
            if item is None or item.message.command_id != cid:
                continue
            r = item.message
            seen.append(f"{arm_pb2.ResultKind.Name(r.kind)} {r.step} {r.detail}".strip())
            if r.kind in kinds:
                return r
        raise AssertionError(f"no result {kinds} of command {cid} within {timeout} s; saw {seen}; {self.log_tail()}")

    def joint_state(self, timeout: float = 5.0) -> joint_pb2.JointState:
        """The newest joint state the arm published (from the backend's 1 kHz state)."""
        item = self.states.recv(timeout=timeout)
        assert item is not None, f"no joint state from the arm; {self.log_tail()}"
        while (newer := self.states.recv(timeout=0.0)) is not None:
            item = newer
        return item.message

    def q(self) -> np.ndarray:
        return np.array(self.joint_state().position_rad)

    def health_info(self) -> dict[str, str]:
        h = query_health(self.session, ROBOT, "arm", timeout=5.0)
        assert h is not None, "the arm does not answer its health query"
        return dict(h.info)

    def log_tail(self, n: int = 3000) -> str:
        return self.log.read_text(errors="replace")[-n:]


# franky-sim's scene has no fruit: the fingers close on nothing, so the test accepts a grasp at any width.
# Its joint servo damps the absolute velocity (tau = kp (q_c - q) - kv dq, kv / kp = 0.1 s): it lags its command
# by 0.1 s times the velocity (a real FR3's joint impedance controller follows the motion generator's velocity
# too), and the simulator itself stalls for fractions of a second on this loaded 2-core box while the states'
# UTC stamps run on (0.5 rad of tracking error seen on the first HOME): the arm plans at a quarter of the
# velocity limits (0.4 by default) and its tracking bound (a collision or stall detector: franky-sim's scene
# has nothing to collide with) allows 1 rad. The deadman of this CI box (the robot PC's is 250 ms).
ARM_SETTINGS = ("min_grasp_width_m=0", "velocity_fraction=0.25", "max_tracking_error_rad=1.0", "deadman_ms=1000")


@pytest.fixture
def arm(franky, router_endpoint, client_session, tmp_path):
    """The arm service, ``backend = "franka"``, on franky-sim, through the real pylibfranka."""
    log = tmp_path / "arm.log"
    sets = ["backend=franka", f"franka_ip={franky.host}", "franka_realtime=false", *ARM_SETTINGS]
    args = [HARVEST, "run", "arm", "--robot", ROBOT, "--connect", router_endpoint]
    for s in sets:
        args += ["--set", s]
    with open(log, "w") as out:  # a file, never a pipe: the arm must never block on its log
        proc = subprocess.Popen(args, env=subprocess_env(), stdout=out, stderr=subprocess.STDOUT, text=True)
    cmd, res, js = stream("arm_command"), stream("arm_result"), stream("joint_state")
    est, rst = stream("arm_estop"), stream("arm_reset")
    s = client_session
    handles = Arm(
        proc,
        log,
        s,
        TypedPublisher(s, cmd.key(ROBOT), cmd.message, cmd.delivery),
        TypedPublisher(s, est.key(ROBOT), est.message, est.delivery),
        TypedPublisher(s, rst.key(ROBOT), rst.message, rst.delivery),
        TypedSubscriber(s, res.key(ROBOT), res.message, res.delivery),
        TypedSubscriber(s, js.key(ROBOT), joint_pb2.JointState, js.delivery),
    )
    try:
        wait_alive(s, ROBOT, "arm", timeout=90.0, proc=proc)
        for key in (cmd.key(ROBOT), est.key(ROBOT), rst.key(ROBOT)):
            wait_matching(s, key)
        yield handles
    finally:
        stop_pid(proc, 15.0)


@pytest.fixture(autouse=True)
def this_process_keeps_its_scheduling_policy():
    """libfranka (kEnforce) raises the thread that opens a robot to SCHED_FIFO: a test that opens one in the test
    process (the start-failure tests) left pytest's main thread at FIFO, which then starved every later test's
    services and failed the launcher's own policy check. Put it back after each test."""
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    yield
    if os.sched_getscheduler(0) != policy or os.sched_getparam(0) != param:
        os.sched_setscheduler(0, policy, param)
