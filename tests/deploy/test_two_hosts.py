"""Two hosts on loopback, two robots on one network, as deploy/README.md ("Two hosts") says to run them.

For each robot, `harvest launch deploy/launch/sim-two-host.toml --host robot-pc` (sim, localiser, arm, harvester) and
`--host edge` (perception) run as separate launchers; panda0's robot PC hosts the router, the three other
launchers connect to it (`--router-connect`), panda1's with `--robot panda1`. All four start at once (boot order
is not ours to choose). Frames must cross from each robot PC to its edge box and masks back (the localiser
resolves them with its joint states), and nothing of one robot may reach the other's services.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
from pathlib import Path

import pytest

from harvest.v1 import camera_pb2, harvester_pb2, perception_pb2
from harvest_core.session import ZenohSettings, open_session
from tests.conftest import HARVEST, REPO
from tests.helpers import free_port, query_health, wait_until

pytestmark = [pytest.mark.integration, pytest.mark.slow]

MANIFEST = str(REPO / "deploy/launch/sim-two-host.toml")
ROBOTS = ("panda0", "panda1")
MIN_MASKS = 3  # per robot, resolved by its localiser


def _launch(tmp: Path, name: str, *args: str) -> subprocess.Popen:
    cwd = tmp / name  # the manifest's log_dir is relative: one folder per launcher
    cwd.mkdir()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(cwd / "launch.log", "wb") as out:
        return subprocess.Popen([HARVEST, "launch", MANIFEST, *args], cwd=cwd, env=env, stdout=out, stderr=out)


class RobotCheck:
    """Counts the frames and masks seen on the network per key, and those whose header names another robot."""

    def __init__(self, session) -> None:
        self.count: dict[str, int] = {}
        self.foreign: list[str] = []
        self._subs = [
            session.declare_subscriber("harvest/*/camera/*/rgbd", lambda s: self._on(s, camera_pb2.RgbdFrame)),
            session.declare_subscriber("harvest/*/perception/masks", lambda s: self._on(s, perception_pb2.InstanceMasks)),
        ]  # fmt: skip

    def _on(self, sample, message_type) -> None:
        key = str(sample.key_expr)
        msg = message_type.FromString(sample.payload.to_bytes())
        self.count[key] = self.count.get(key, 0) + 1
        if msg.header.robot_id != key.split("/")[1]:
            self.foreign.append(f"{key}: {msg.header.robot_id}")

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def _harvester_status(session, robot: str) -> harvester_pb2.HarvesterControlReply:
    """The status reply of the robot's harvester (the launcher starts it last, after the arm: waited for)."""
    from harvest_core.keys import HARVESTER_CONTROL, queryable_key
    from harvest_core.pubsub import decode, encoding_for
    from tests.helpers import is_alive

    wait_until(lambda: is_alive(session, robot, "harvester"), timeout=120.0, poll=0.5, what=f"{robot}'s harvester")
    req = harvester_pb2.HarvesterControlRequest(action=harvester_pb2.HARVESTER_ACTION_STATUS, requested_by="tests")
    enc = encoding_for(harvester_pb2.HarvesterControlRequest)
    key = queryable_key(robot, HARVESTER_CONTROL)
    replies = list(session.get(key, payload=req.SerializeToString(), encoding=enc, timeout=10.0))
    answers = [r.ok for r in replies if r.ok is not None]
    errors = [r.err.payload.to_string() for r in replies if r.ok is None]
    assert len(answers) == 1 and not errors, f"{len(answers)} harvesters answered {key} (errors: {errors})"
    return decode(answers[0].payload.to_bytes(), harvester_pb2.HarvesterControlReply)


def test_two_hosts_per_robot_streams_cross_and_robots_stay_apart(tmp_path):
    router = f"tcp/127.0.0.1:{free_port()}"
    launchers = {
        "panda0-edge": _launch(tmp_path, "panda0-edge", "--host", "edge", "--router-connect", router),
        "panda1-edge": _launch(tmp_path, "panda1-edge", "--host", "edge", "--robot", "panda1", "--router-connect", router),
        "panda1-robot-pc": _launch(tmp_path, "panda1-robot-pc", "--host", "robot-pc", "--robot", "panda1",
                                   "--router-connect", router),
        "panda0-robot-pc": _launch(tmp_path, "panda0-robot-pc", "--host", "robot-pc", "--router-listen", router),
    }  # fmt: skip
    session = open_session(ZenohSettings(connect=[router]), wait_s=60.0)
    check = RobotCheck(session)

    def logs() -> str:
        return "\n".join(f"--- {n}\n{(tmp_path / n / 'launch.log').read_text()[-1500:]}" for n in launchers)

    def resolved(robot: str) -> int:
        for name, p in launchers.items():
            assert p.poll() is None, f"launcher {name} exited {p.returncode}:\n{logs()}"
        h = query_health(session, robot, "localiser", timeout=0.5)
        masks = [s for s in (h.streams if h else []) if s.key == f"harvest/{robot}/perception/masks"]
        return masks[0].processed if masks else 0

    try:
        for robot in ROBOTS:
            wait_until(lambda robot=robot: resolved(robot) >= MIN_MASKS, timeout=150.0, poll=0.5,
                       what=f"{robot}'s localiser to resolve {MIN_MASKS} masks from its edge box")  # fmt: skip
        streams = subprocess.run([HARVEST, "streams", "--json", "-e", router, "--timeout", "2"],
                                 capture_output=True, text=True, timeout=60, check=True)  # fmt: skip
        table = json.loads(streams.stdout)
        for robot in ROBOTS:
            edge = query_health(session, robot, "perception")
            assert edge is not None
            frames = next(s for s in edge.streams if s.key == f"harvest/{robot}/camera/wrist/rgbd")
            assert frames.received >= MIN_MASKS  # robot PC -> edge box
            masks = table[f"harvest/{robot}/perception/masks"]
            # each robot's keys have only that robot's services on them: its edge box publishes, its PC subscribes
            assert list(masks["publishers"]) == [f"{robot}/perception"], masks
            assert {s.split("/")[0] for s in masks["subscribers"]} == {robot} and f"{robot}/localiser" in masks[
                "subscribers"
            ]
            assert list(table[f"harvest/{robot}/camera/wrist/rgbd"]["publishers"]) == [f"{robot}/sim"]
            # the robot PC runs the harvester too: idle (it never starts by itself), answering on its robot's key
            status = _harvester_status(session, robot)
            assert status.state == harvester_pb2.HARVESTER_STATE_IDLE and status.header.robot_id == robot, status
        assert all(k.split("/")[1] in ROBOTS for k in table), sorted(table)
        assert check.foreign == []  # no frame or mask under one robot's key names the other
        assert all(check.count.get(f"harvest/{r}/perception/masks", 0) >= MIN_MASKS for r in ROBOTS), check.count
    finally:
        check.close()
        session.close()
        # the router's host last: the others would otherwise wait for it to come back
        for name in ("panda0-edge", "panda1-edge", "panda1-robot-pc", "panda0-robot-pc"):
            p = launchers[name]
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
            try:
                p.wait(30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(10)
    assert all(p.returncode == 0 for p in launchers.values()), logs()
