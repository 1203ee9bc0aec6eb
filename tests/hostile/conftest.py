"""The stack under attack: a router in the test process and the real services as separate OS processes (sim with
ground-truth masks, oracle perception, localiser, arm on robot ``hostile``; model perception on robot
``hostile2``, the target of the frame bombs). One stack for the tests of this package (start-up is most of its
time), stopped after the last of them: with session scope it ran, rendering and segmenting, through the rest of
the suite, on CI's two cores."""

from __future__ import annotations

import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from harvest.v1 import health_pb2, joint_pb2
from harvest_core.joints import ArmJointState, JointMessageError, parse_joint_state
from harvest_core.keys import stream
from harvest_core.pubsub import TypedSubscriber
from harvest_core.robot import ARM_JOINTS, BASE_FRAME
from harvest_core.session import ZenohSettings, command_rate_limit_override, open_session
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import free_port, query_health, stop_processes, wait_alive

ROBOT, BOMB_ROBOT = "hostile", "hostile2"


def from_the_simulator(msg: joint_pb2.JointState) -> ArmJointState | None:
    """The arm joints of a joint state as the simulator writes it (``joint_state_msg``); None for anything else."""
    if msg.header.frame_id != BASE_FRAME or msg.header.robot_id != ROBOT or tuple(msg.names) != ARM_JOINTS:
        return None
    try:
        return parse_joint_state(msg)
    except JointMessageError:
        return None


@dataclass
class Stack:
    session: object
    endpoint: str
    procs: dict[str, subprocess.Popen]
    logs: dict[str, Path]
    states: TypedSubscriber = field(init=False)

    def __post_init__(self) -> None:
        js = stream("joint_state")
        self.states = TypedSubscriber(self.session, js.key(ROBOT), joint_pb2.JointState, js.delivery)

    def health(self, service: str, robot: str = ROBOT) -> health_pb2.Health:
        h = query_health(self.session, robot, service, timeout=5.0)
        assert h is not None, f"{robot}/{service} does not answer its health query"
        return h

    def counters(self, service: str, key: str, robot: str = ROBOT) -> health_pb2.StreamStats:
        for st in self.health(service, robot).streams:
            if st.key == key:
                return st
        return health_pb2.StreamStats(key=key)

    def robot_state(self) -> tuple[np.ndarray, float, int]:
        """Joint positions, gripper width and stamp of the newest joint state from the simulator. The attacks put
        their own joint states on the same key, and one of them can be the newest (an ERROR in CI: an empty
        position read as the robot's): those are skipped."""
        deadline = time.monotonic() + 5.0
        state = None
        while state is None and (left := deadline - time.monotonic()) > 0:
            item = self.states.recv(timeout=left)
            while item is not None and (newer := self.states.recv(timeout=0.0)) is not None:
                item = newer
            state = from_the_simulator(item.message) if item is not None else None
        assert state is not None, "no joint state from the simulator"
        return state.position_rad, state.gripper_width_m, state.stamp_ns

    def log_tail(self, name: str, n: int = 4000) -> str:
        return self.logs[name].read_text(errors="replace")[-n:]


@pytest.fixture(scope="package")
def stack(tmp_path_factory):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    # the hardened router: each client's commands limited (harvest router --command-rate-limit)
    router = open_session(
        ZenohSettings(mode="router", connect=[], listen=[endpoint], overrides=[command_rate_limit_override()])
    )
    session = open_session(ZenohSettings(connect=[endpoint]))
    logs_dir = tmp_path_factory.mktemp("hostile-logs")
    common = ["--connect", endpoint]
    commands = {
        "sim": ["sim", "--seed", "3", "--occlusion", "zero", "--set", "n_fruits=1", "--frame-rate", "2", "--gt-masks"],
        "arm": ["arm"],
        "localiser": ["localiser"],
        "oracle": ["perception", "--oracle"],
        "perception": ["perception", "--threads", "1", "--robot", BOMB_ROBOT],
    }
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}
    try:
        for name, args in commands.items():
            robot = [] if "--robot" in args else ["--robot", ROBOT]
            logs[name] = logs_dir / f"{name}.log"
            with open(logs[name], "w") as out:  # a file, never a pipe: a flood of warnings must not block a service
                procs[name] = subprocess.Popen(
                    [HARVEST, "run", *args, *robot, *common], env=subprocess_env(), stdout=out, stderr=out, text=True
                )
            if name == "sim":  # the oracle checks for the simulator at start
                wait_alive(session, ROBOT, "sim", timeout=90.0, proc=procs["sim"])
        for name, service, robot in (
            ("arm", "arm", ROBOT),
            ("localiser", "localiser", ROBOT),
            ("oracle", "perception", ROBOT),
            ("perception", "perception", BOMB_ROBOT),
        ):
            wait_alive(session, robot, service, timeout=90.0, proc=procs[name])
        s = Stack(session, endpoint, procs, logs)
        s.robot_state()  # the joint stream flows
        yield s
    finally:
        stop_processes(procs.values())
        session.close()
        router.close()


@pytest.fixture(scope="package")
def rest_pose(stack):
    """Where the robot stands before any attack: nothing may move it."""
    q, width, _ = stack.robot_state()
    return q, width


@pytest.fixture(autouse=True)
def nothing_crashes_nothing_moves(stack, rest_pose):
    yield
    for name, p in stack.procs.items():
        assert p.poll() is None, f"{name} exited ({p.returncode}): {stack.log_tail(name)}"
    q, width, _ = stack.robot_state()
    q0, width0 = rest_pose
    # 10 mrad: every attack's trajectory moves 50+ mrad; an e-stop's hold of the measured position lets the
    # servos sag a few mrad under gravity (the setpoint moves from the home pose to where the arm hangs)
    assert float(np.max(np.abs(q - q0))) < 1e-2, f"the robot moved: {np.round(q - q0, 4).tolist()}"
    assert abs(width - width0) < 1e-3, f"the gripper moved from {width0:.4f} to {width:.4f} m"
