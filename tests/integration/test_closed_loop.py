"""Sim and arm as separate processes over Zenoh: a pick of a fully visible fruit from ground truth."""

from __future__ import annotations

import logging
import time

import numpy as np
import pytest

from harvest.v1 import arm_pb2, joint_pb2, sim_pb2
from harvest_core.keys import SIM_GROUND_TRUTH, sim_key, stream
from harvest_core.pubsub import TypedPublisher, TypedSubscriber, decode, encoding_for
from tests.conftest import HARVEST, spawn
from tests.helpers import robot_stamped, wait_alive, wait_matching

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def ground_truth(session, robot: str) -> sim_pb2.GroundTruth:
    req = sim_pb2.GroundTruthRequest()
    for reply in session.get(
        sim_key(robot, SIM_GROUND_TRUTH),
        payload=req.SerializeToString(),
        encoding=encoding_for(sim_pb2.GroundTruthRequest),
        timeout=20.0,
    ):
        assert reply.ok is not None, reply.err.payload.to_string()
        return decode(reply.ok.payload.to_bytes(), sim_pb2.GroundTruth)
    raise TimeoutError("no ground truth reply")


@pytest.fixture
def sim_and_arm(router_endpoint, client_session):
    common = ["--connect", router_endpoint, "--robot", "loop"]
    sim = spawn(
        HARVEST, "run", "sim", "--seed", "3", "--occlusion", "zero", "--set", "n_fruits=1", "--frame-rate", "1", *common
    )
    # the real-hardware deadman (250 ms, the default): the sim renders off its physics thread
    arm = spawn(HARVEST, "run", "arm", *common)
    try:
        wait_alive(client_session, "loop", "sim", timeout=90.0, proc=sim)
        wait_alive(client_session, "loop", "arm", timeout=90.0, proc=arm)
        yield sim, arm
    finally:
        for p in (arm, sim):
            p.terminate()
        for p in (arm, sim):
            try:
                p.wait(timeout=15)
            except Exception:
                p.kill()


def test_pick_from_ground_truth_over_zenoh(client_session, sim_and_arm):
    gt = ground_truth(client_session, "loop")
    [fruit] = gt.fruits
    c = fruit.pose_base.position
    radius = float(np.mean([fruit.radii_m.x, fruit.radii_m.y, fruit.radii_m.z]))
    cmd_stream, res_stream = stream("arm_command"), stream("arm_result")
    results = TypedSubscriber(client_session, res_stream.key("loop"), res_stream.message, res_stream.delivery)
    pub = TypedPublisher(client_session, cmd_stream.key("loop"), cmd_stream.message, cmd_stream.delivery)
    cmd = arm_pb2.ArmCommand(
        command_id=1, type=arm_pb2.ARM_COMMAND_HARVEST, target_stamp_ns=gt.header.stamp_ns, target_ttl_ns=int(600e9)
    )
    # front-surface picking point (docs/conventions.md): the centre moved one radius back along the approach axis
    cmd.target.point_base_m.x, cmd.target.point_base_m.y, cmd.target.point_base_m.z = c.x - radius, c.y, c.z
    wait_matching(client_session, cmd_stream.key("loop"))  # one-shot command: the arm must have subscribed
    pub.put(robot_stamped(client_session, "loop", cmd))
    final = None
    deadline = time.monotonic() + 240
    steps = []
    while time.monotonic() < deadline and final is None:
        item = results.recv(timeout=0.5)
        if item is None or item.message.command_id != 1:
            continue
        steps.append((arm_pb2.ResultKind.Name(item.message.kind), item.message.step, item.message.detail))
        if item.message.kind in (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED):
            final = item.message
    assert final is not None, f"no final result; saw {steps}"
    assert final.kind == arm_pb2.RESULT_SUCCEEDED, (
        f"{arm_pb2.FailureReason.Name(final.failure)}: {final.detail} {steps}"
    )
    after = {f.fruit_id: f for f in ground_truth(client_session, "loop").fruits}
    assert after[fruit.fruit_id].in_basket, "the arm reported success but the fruit is not in the basket"


def _start_pick(session, command_id: int):
    """Send a harvest of the scene's one fruit (from ground truth) and return once the arm is on its way to it:
    ``(fruit, results, states, publisher)``."""
    gt = ground_truth(session, "loop")
    [fruit] = gt.fruits
    c = fruit.pose_base.position
    radius = float(np.mean([fruit.radii_m.x, fruit.radii_m.y, fruit.radii_m.z]))
    cmd_stream, res_stream, js = stream("arm_command"), stream("arm_result"), stream("joint_state")
    results = TypedSubscriber(session, res_stream.key("loop"), res_stream.message, res_stream.delivery)
    states = TypedSubscriber(session, js.key("loop"), joint_pb2.JointState, js.delivery)
    pub = TypedPublisher(session, cmd_stream.key("loop"), cmd_stream.message, cmd_stream.delivery)
    cmd = arm_pb2.ArmCommand(
        command_id=command_id,
        type=arm_pb2.ARM_COMMAND_HARVEST,
        target_stamp_ns=gt.header.stamp_ns,
        target_ttl_ns=int(600e9),
    )
    cmd.target.point_base_m.x, cmd.target.point_base_m.y, cmd.target.point_base_m.z = c.x - radius, c.y, c.z
    wait_matching(session, cmd_stream.key("loop"))
    pub.put(robot_stamped(session, "loop", cmd))
    deadline = time.monotonic() + 120
    moving = False
    while time.monotonic() < deadline and not moving:  # the arm has left home: it is on its way to the fruit
        item = results.recv(timeout=0.5)
        moving = item is not None and item.message.kind == arm_pb2.RESULT_STEP_DONE and item.message.step == "home"
    assert moving, "the pick never started"
    return fruit, results, states, pub


def test_the_robot_stops_when_its_commander_dies_mid_motion(client_session, sim_and_arm):
    """The attack: the arm service killed 0.3 s into an approach, and the robot finished it unsupervised."""
    import signal

    from tests.helpers import query_health

    sim, arm = sim_and_arm
    fruit, results, states, pub = _start_pick(client_session, 2)
    time.sleep(0.3)  # the kill lands 0.3 s into the approach: the thing under test
    arm.send_signal(signal.SIGKILL)
    arm.wait(timeout=10)
    time.sleep(1.0)  # the liveliness token goes within milliseconds; the servos settle
    first = last = states.recv(timeout=5.0)
    time.sleep(1.0)  # a measurement window: the robot must not move
    while (newer := states.recv(timeout=0.0)) is not None:
        last = newer
    assert first is not None and last is not None
    assert np.max(np.abs(np.array(last.message.position_rad) - np.array(first.message.position_rad))) < 2e-3
    h = query_health(client_session, "loop", "sim", timeout=5.0)
    assert h is not None and h.info["stops_on_lost_commander"] == "1"
    after = {f.fruit_id: f for f in ground_truth(client_session, "loop").fruits}
    assert not after[fruit.fruit_id].in_basket


def _final(results, command_id: int, timeout_s: float):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        item = results.recv(timeout=0.5)
        if item is not None and item.message.command_id == command_id and item.message.kind in FINAL_KINDS:
            return item.message
    return None


FINAL_KINDS = (arm_pb2.RESULT_SUCCEEDED, arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED)


def test_the_robot_stops_when_its_commander_freezes_mid_motion(client_session, sim_and_arm):
    """A frozen arm service (SIGSTOP) keeps its liveliness token for its whole lease (10 s): the robot played
    on. Its heartbeat stops, and the simulator holds the robot within the watchdog period; once the service
    runs again the interrupted pick fails and the next command works."""
    import signal

    from tests.helpers import is_alive, query_health

    sim, arm = sim_and_arm
    fruit, results, states, pub = _start_pick(client_session, 3)
    time.sleep(0.3)  # the freeze lands 0.3 s into the approach: the thing under test
    arm.send_signal(signal.SIGSTOP)
    try:
        watchdog_s = 0.5  # SimConfig.commander_watchdog_s
        time.sleep(watchdog_s + 1.0)  # frozen past the watchdog: the thing under test
        assert is_alive(client_session, "loop", "arm"), "the frozen service's token should still be up"
        first = last = states.recv(timeout=5.0)
        time.sleep(1.0)  # a measurement window: the robot must not move
        while (newer := states.recv(timeout=0.0)) is not None:
            last = newer
        assert first is not None and last is not None
        assert np.max(np.abs(np.array(last.message.position_rad) - np.array(first.message.position_rad))) < 2e-3
        h = query_health(client_session, "loop", "sim", timeout=5.0)
        assert h is not None and h.info["stops_on_lost_commander"] == "1", dict(h.info) if h else None
        why = h.info["last_stop_reason"]
        assert why.startswith("no heartbeat from arm for "), why
        silence_s = float(why.removeprefix("no heartbeat from arm for ").split(" s")[0])
        assert watchdog_s <= silence_s < watchdog_s + 0.25, why  # the stop latency
        logging.getLogger(__name__).info("watchdog stop: %s", why)
    finally:
        arm.send_signal(signal.SIGCONT)
    interrupted = _final(results, 3, 30.0)
    assert interrupted is not None and interrupted.kind == arm_pb2.RESULT_FAILED, interrupted
    after = {f.fruit_id: f for f in ground_truth(client_session, "loop").fruits}
    assert not after[fruit.fruit_id].in_basket
    # Right after SIGCONT the arm receives the joint states of its freeze as a backlog, all at once. A command
    # planned then started from a state seconds old and the simulator refused it as stamped in the past (2 of 2
    # full-suite runs, never alone; the test used to wait a second here). The arm now waits for the live stream.
    pub.put(robot_stamped(client_session, "loop", arm_pb2.ArmCommand(command_id=4, type=arm_pb2.ARM_COMMAND_HOME)))
    home = _final(results, 4, 60.0)
    assert home is not None and home.kind == arm_pb2.RESULT_SUCCEEDED, home
    h = query_health(client_session, "loop", "arm", timeout=5.0)
    assert h is not None
    logging.getLogger(__name__).info("arm after the freeze: %s", dict(h.info))
