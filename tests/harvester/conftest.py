"""A real stack for the harvester's tests: a router in the test process and, as OS processes, the sim (three
fruits, ground-truth masks), oracle perception, the localiser, the arm and the harvester on robot ``harvest``.
One stack for the package (start-up is most of its time); each test resets the scene it needs through the
simulator's queryable, as an evaluation harness does (the harvester itself never touches sim/*)."""

from __future__ import annotations

import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from harvest.v1 import arm_pb2, harvester_pb2, sim_pb2
from harvest_core.keys import HARVESTER_CONTROL, SIM_GROUND_TRUTH, SIM_RESET, queryable_key, stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, decode, encoding_for
from harvest_core.robot_clock import RobotClock
from harvest_core.session import ZenohSettings, open_session
from tests.conftest import HARVEST, subprocess_env
from tests.helpers import free_port, stop_processes, wait_alive, wait_matching, wait_until

ROBOT = "harvest"
H = harvester_pb2


@dataclass
class HarvestStack:
    session: object
    endpoint: str
    procs: dict[str, subprocess.Popen]
    logs: dict[str, Path]
    logs_dir: Path
    commands: list = field(default_factory=list)  # (monotonic, ArmCommand) seen on arm/command
    results: list = field(default_factory=list)  # (monotonic, ArmResult)
    progress: list = field(default_factory=list)

    def __post_init__(self) -> None:
        self._lock = threading.Lock()
        cmd, res, pr = stream("arm_command"), stream("arm_result"), stream("harvester_progress")
        self._subs = [
            TypedSubscriber(self.session, cmd.key(ROBOT), cmd.message, cmd.delivery, on_message=self._on_cmd),
            TypedSubscriber(self.session, res.key(ROBOT), res.message, res.delivery, on_message=self._on_res),
            TypedSubscriber(self.session, pr.key(ROBOT), pr.message, pr.delivery, on_message=self._on_progress),
        ]
        es, rs = stream("arm_estop"), stream("arm_reset")
        self.estop_pub = TypedPublisher(self.session, es.key(ROBOT), es.message, es.delivery, realtime=True)
        self.reset_pub = TypedPublisher(self.session, rs.key(ROBOT), rs.message, rs.delivery)
        self.clock = RobotClock(self.session, ROBOT)

    def _on_cmd(self, item) -> None:
        with self._lock:
            self.commands.append((time.monotonic(), item.message))

    def _on_res(self, item) -> None:
        with self._lock:
            self.results.append((time.monotonic(), item.message))

    def _on_progress(self, item) -> None:
        with self._lock:
            self.progress.append(item.message)
            del self.progress[:-200]

    # ---- control and views -------------------------------------------------------------------------------------
    def control(self, action, timeout: float = 10.0, **kw) -> H.HarvesterControlReply:
        req = H.HarvesterControlRequest(action=action, requested_by="tests", **kw)
        return self.control_raw(req.SerializeToString(), timeout)

    def control_raw(self, payload: bytes, timeout: float = 10.0):
        key = queryable_key(ROBOT, HARVESTER_CONTROL)
        enc = encoding_for(H.HarvesterControlRequest)
        for reply in self.session.get(key, payload=payload, encoding=enc, timeout=timeout):
            if reply.ok is not None:
                return decode(reply.ok.payload.to_bytes(), H.HarvesterControlReply)
            return reply.err.payload.to_string()
        raise AssertionError(f"no reply from {key}")

    def start(self, mode=H.HARVEST_MODE_TREE, **kw) -> H.HarvesterControlReply:
        """A start, accepted; repeated while the arm reports a passing fault (its joint-state deadman trips
        while the simulator resets the scene), as an operator would."""
        transient = (H.CONTROL_REFUSAL_ARM_FAULT, H.CONTROL_REFUSAL_ARM_UNAVAILABLE)
        got = {}

        def accepted():
            got["r"] = r = self.control(H.HARVESTER_ACTION_START, mode=mode, **kw)
            assert isinstance(r, H.HarvesterControlReply) and (r.accepted or r.refusal in transient), r
            return r if r.accepted else None

        return wait_until(accepted, 30.0, f"a start accepted (last: {got.get('r')})", poll=0.5)

    def latest(self) -> H.HarvesterProgress | None:
        with self._lock:
            return self.progress[-1] if self.progress else None

    def wait_state(self, state, timeout: float = 120.0, run_id: int | None = None) -> H.HarvesterProgress:
        def ok():
            p = self.latest()
            return p if p is not None and p.state == state and (run_id is None or p.run_id == run_id) else None

        return wait_until(ok, timeout, f"harvester {H.HarvesterState.Name(state)}", poll=0.1)

    def commands_after(self, t: float) -> list:
        with self._lock:
            return [c for (at, c) in self.commands if at > t]

    def results_of(self, command_id: int) -> list:
        with self._lock:
            return [r for (_, r) in self.results if r.command_id == command_id]

    def final_of(self, command_id: int):
        finals = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)
        return next((r for r in self.results_of(command_id) if r.kind in finals), None)

    def wait_arm_moving_for_harvest(self, after: float, timeout: float = 120.0) -> arm_pb2.ArmCommand:
        """The harvester's HARVEST sent after ``after`` once the arm reports a step of it done (it is moving)."""

        def moving():
            for c in self.commands_after(after):
                if c.type == arm_pb2.ARM_COMMAND_HARVEST and any(
                    r.kind == arm_pb2.RESULT_STEP_DONE for r in self.results_of(c.command_id)
                ):
                    return c
            return None

        return wait_until(moving, timeout, "the arm on its way to a fruit", poll=0.05)

    def reset_scene(self, seed: int = 3, level=sim_pb2.OCCLUSION_ZERO) -> sim_pb2.GroundTruth:
        req = sim_pb2.SimResetRequest(seed=seed, requested_by="tests/harvester")
        req.fruit_occlusion.append(level)

        def attempt():
            for reply in self.session.get(
                queryable_key(ROBOT, SIM_RESET),
                payload=req.SerializeToString(),
                encoding=encoding_for(sim_pb2.SimResetRequest),
                timeout=20.0,
            ):
                if reply.ok is not None:
                    r = decode(reply.ok.payload.to_bytes(), sim_pb2.SimResetReply)
                    return r.ground_truth if r.ok else None
            return None

        return wait_until(attempt, 60.0, "a scene reset (the arm's last motion may be ending)", poll=0.5)

    def ground_truth(self) -> sim_pb2.GroundTruth:
        for reply in self.session.get(
            queryable_key(ROBOT, SIM_GROUND_TRUTH),
            payload=sim_pb2.GroundTruthRequest().SerializeToString(),
            encoding=encoding_for(sim_pb2.GroundTruthRequest),
            timeout=20.0,
        ):
            assert reply.ok is not None, reply.err.payload.to_string()
            return decode(reply.ok.payload.to_bytes(), sim_pb2.GroundTruth)
        raise AssertionError("no ground truth")

    def arm_command(self, kind) -> arm_pb2.ArmCommand:
        cmd = arm_pb2.ArmCommand(command_id=int(time.time() * 1000) % 1_000_000_000 + 3_000_000_000, type=kind)
        cmd.header.robot_id = ROBOT
        # on the robot clock: the arm refuses a command ahead of it, and a RESET clears only the e-stops taken
        # in before its stamp (the simulator's clock is not the wall clock)
        cmd.header.stamp_ns = self.clock.now_ns(wait_s=5.0)
        return cmd

    def estop(self) -> None:
        self.estop_pub.put(self.arm_command(arm_pb2.ARM_COMMAND_ESTOP))

    def reset_estop(self) -> None:
        self.reset_pub.put(self.arm_command(arm_pb2.ARM_COMMAND_RESET))

    def spawn_harvester(self) -> subprocess.Popen:
        log = self.logs_dir / f"harvester-{len([k for k in self.logs if k.startswith('harvester')])}.log"
        self.logs["harvester"] = log
        with open(log, "w") as out:
            p = subprocess.Popen(
                [sys.executable, "-m", "harvest_harvester", "run", "--robot", ROBOT, "--connect", self.endpoint,
                 "--set", "target_timeout_s=3", "--set", "empty_view_s=1.5"],
                env=subprocess_env(), stdout=out, stderr=out, text=True,
            )  # fmt: skip
        self.procs["harvester"] = p
        wait_alive(self.session, ROBOT, "harvester", timeout=60.0, proc=p)
        return p

    def ensure_idle(self) -> None:
        """Between tests: no run, the arm not e-stopped."""
        self.reset_estop()
        p = self.latest()
        if p is not None and p.state in (H.HARVESTER_STATE_SCANNING, H.HARVESTER_STATE_LOOKING,
                                         H.HARVESTER_STATE_PICKING, H.HARVESTER_STATE_PAUSED):  # fmt: skip
            self.control(H.HARVESTER_ACTION_STOP)
            self.wait_state(H.HARVESTER_STATE_IDLE, timeout=120.0)

    def log_tail(self, name: str, n: int = 4000) -> str:
        return self.logs[name].read_text(errors="replace")[-n:]

    def close(self) -> None:
        for s in self._subs:
            s.close()
        self.estop_pub.close()
        self.reset_pub.close()
        self.clock.close()


@pytest.fixture(scope="package")
def hstack(tmp_path_factory):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = open_session(ZenohSettings(mode="router", connect=[], listen=[endpoint]))
    session = open_session(ZenohSettings(connect=[endpoint]))
    logs_dir = tmp_path_factory.mktemp("harvester-logs")
    common = ["--robot", ROBOT, "--connect", endpoint]
    commands = {
        "sim": ["sim", "--seed", "3", "--occlusion", "zero", "--set", "n_fruits=3", "--frame-rate", "2", "--gt-masks"],
        "oracle": ["perception", "--oracle"],
        "localiser": ["localiser"],
        "arm": ["arm"],
    }
    procs: dict[str, subprocess.Popen] = {}
    logs: dict[str, Path] = {}
    stack = None
    try:
        for name, args in commands.items():
            logs[name] = logs_dir / f"{name}.log"
            with open(logs[name], "w") as out:
                procs[name] = subprocess.Popen(
                    [HARVEST, "run", *args, *common], env=subprocess_env(), stdout=out, stderr=out, text=True
                )
            if name == "sim":
                wait_alive(session, ROBOT, "sim", timeout=90.0, proc=procs["sim"])
        for name, service in (("oracle", "perception"), ("localiser", "localiser"), ("arm", "arm")):
            wait_alive(session, ROBOT, service, timeout=90.0, proc=procs[name])
        stack = HarvestStack(session, endpoint, procs, logs, logs_dir)
        stack.spawn_harvester()
        wait_matching(session, stream("arm_estop").key(ROBOT))
        wait_until(stack.latest, 30.0, "harvester progress")
        yield stack
    finally:
        if stack is not None:
            stack.close()
        stop_processes(procs.values())
        session.close()
        router.close()


@pytest.fixture
def stack(hstack):
    hstack.ensure_idle()
    yield hstack
    for name, p in hstack.procs.items():
        assert p.poll() is None or name == "harvester", f"{name} exited ({p.returncode}): {hstack.log_tail(name)}"
    assert hstack.procs["harvester"].poll() is None, f"harvester exited: {hstack.log_tail('harvester')}"
