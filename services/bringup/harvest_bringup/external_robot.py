"""`harvest demo --backend franka`: what the launch side does around the trials when the arm is a robot of its own
(franky-sim over libfranka's protocol, the simulator mirroring it): HOME it before the first trial (it starts
where its own simulator put it, not at the home view the scene's occlusion was set for), and write the arm's
1 kHz loop timing (its health info) beside the trials."""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from harvest.v1 import arm_pb2, health_pb2
from harvest_core.keys import health_key, stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from harvest_core.robot_clock import RobotClock

log = logging.getLogger("harvest.demo")
HOME_TIMEOUT_S = 240.0
FINAL = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)


def before_trials(session, robot: str, timeout_s: float = HOME_TIMEOUT_S, tries: int = 3) -> bool:
    """HOME the arm and wait for its final result; a failed HOME (franky-sim stalls on a loaded machine: a
    tracking error) is sent again as a new command, up to ``tries`` in all. Logged; the trials go on either way
    (each pick starts with its own HOME step) and say what failed."""
    cmd_st, res_st = stream("arm_command"), stream("arm_result")
    results = TypedSubscriber(session, res_st.key(robot), res_st.message, res_st.delivery)
    commands = TypedPublisher(session, cmd_st.key(robot), cmd_st.message, cmd_st.delivery)
    ok = False
    with RobotClock(session, robot) as clock:
        time.sleep(1.0)  # the arm's command subscriber is matched by now (it is alive)
        for attempt in range(tries):
            cid = 1_000_000 + attempt  # apart from the trials' command ids
            cmd = arm_pb2.ArmCommand(command_id=cid, type=arm_pb2.ARM_COMMAND_HOME)
            cmd.header.robot_id = robot
            commands.put(clock.stamp(cmd))
            r = _final(results, cid, timeout_s)
            if r is None:
                log.warning("HOME before the trials: no final result in %g s", timeout_s)
                break
            log.info("HOME before the trials (%d): %s %s", attempt + 1, arm_pb2.ResultKind.Name(r.kind), r.detail)
            if r.kind == arm_pb2.RESULT_SUCCEEDED:
                ok = True
                break
    results.close()
    commands.close()
    return ok


def _final(results, cid: int, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        item = results.recv(timeout=0.5)
        if item is not None and item.message.command_id == cid and item.message.kind in FINAL:
            return item.message
    return None


def loop_timing(session, robot: str) -> dict[str, str]:
    """The arm's ``loop_*`` health info (the franka backend's 1 kHz loop), or {} when the arm does not answer."""
    for reply in session.get(health_key(robot, "arm"), timeout=5.0):
        if reply.ok is not None:
            h = health_pb2.Health.FromString(reply.ok.payload.to_bytes())
            return {k: v for k, v in h.info.items() if k.startswith("loop_") or k == "backend"}
    return {}


def record_loop_timing(session, robot: str, run_dir: Path | str | None) -> dict[str, str]:
    info = loop_timing(session, robot)
    log.info("arm control loop: %s", info)
    if run_dir is not None and info:
        (Path(run_dir) / "loop_timing.json").write_text(json.dumps(info, indent=2, sort_keys=True) + "\n")
    return info
