"""The arm's command router (harvest_arm.router) without Zenoh: e-stop batches latch and are acknowledged, ESTOP on
arm/command latches on arrival, RESET only on its own key and only for the e-stops taken in before its stamp,
other commands queued with their e-stop epoch, checked and handed to the executive."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import pytest

from harvest.v1 import arm_pb2
from harvest_arm.errors import NoRobotState
from harvest_arm.router import CommandRouter, EStopTaken
from harvest_arm.safety import EStopLatch
from harvest_core.pubsub import encoding_for
from harvest_core.stats import StreamCounters
from tests.helpers import wait_until

ROBOT = "panda0"


class FakeExecutive:
    def __init__(self, estop: EStopLatch) -> None:
        self.estop = estop
        self.handled: list[arm_pb2.ArmCommand] = []
        self.refused: list[tuple[int, int, str]] = []
        self.urgent: list[arm_pb2.ArmResult] = []
        self.stale: str | None = None
        self.crash = False

    def on_command(self, cmd: arm_pb2.ArmCommand) -> None:
        if self.crash:
            raise RuntimeError("a bug")
        if cmd.type == arm_pb2.ARM_COMMAND_RESET:
            self.estop.reset()
        self.handled.append(cmd)

    def refuse(self, command_id: int, failure: int, detail: str) -> None:
        self.refused.append((command_id, failure, detail))

    def refuse_if_stale(self, cmd: arm_pb2.ArmCommand) -> str | None:
        return self.stale

    def send_urgent(self, r: arm_pb2.ArmResult) -> None:
        self.urgent.append(r)


class Robot:
    """The robot clock the router reads (a state's stamp); ``None``: no state."""

    def __init__(self) -> None:
        self.now_ns: int | None = 5_000_000_000

    def read_state(self):
        if self.now_ns is None:
            raise NoRobotState("no state")
        return SimpleNamespace(stamp_ns=self.now_ns)


def _router():
    estop, robot = EStopLatch(), Robot()
    ex = FakeExecutive(estop)
    counters = [StreamCounters(f"harvest/{ROBOT}/arm/{k}") for k in ("command", "reset", "estop")]
    router = CommandRouter(ex, estop, EStopTaken(robot.read_state), ROBOT, *counters, ack_period_s=0.002)
    return router.start(), ex, estop, robot


def _cmd(kind: int, command_id: int = 1, stamp_ns: int = 0) -> arm_pb2.ArmCommand:
    cmd = arm_pb2.ArmCommand(command_id=command_id, type=kind)
    cmd.header.stamp_ns, cmd.header.robot_id = stamp_ns, ROBOT
    return cmd


def _sample(payload: bytes):
    return SimpleNamespace(payload=SimpleNamespace(to_bytes=lambda: payload), encoding=encoding_for(arm_pb2.ArmCommand))


def _acked_ids(ex: FakeExecutive) -> list[int]:
    return [i for r in ex.urgent for i in (r.acknowledged_command_ids or [r.command_id])]


def test_every_message_on_arm_estop_latches_and_only_estops_are_acknowledged_by_id():
    router, ex, estop, _ = _router()
    try:
        batch = [
            _sample(_cmd(arm_pb2.ARM_COMMAND_ESTOP, 7).SerializeToString()),
            _sample(b""),
            _sample(b"\xff\xff not a protobuf"),
            _sample(_cmd(arm_pb2.ARM_COMMAND_HOME, 8).SerializeToString()),
        ]
        with router.safety_lock:
            router.on_estops(batch)
        assert estop.active and "ESTOP command 7" in estop.reason
        assert router.info["estops"] == "4"
        c = router.estops
        assert (c.received, c.processed) == (4, 4) and c.drop_reasons.get("not_estop") == 1
        assert c.malformed == 2
        wait_until(lambda: 7 in _acked_ids(ex), 5, "the ESTOP acknowledged")
        assert 8 not in _acked_ids(ex)
    finally:
        router.close()


def test_an_undecodable_message_alone_latches_fail_safe():
    router, _, estop, _ = _router()
    try:
        with router.safety_lock:
            router.on_estops([_sample(b"\x08")])
        assert estop.active and "fail-safe" in estop.reason
    finally:
        router.close()


def test_the_estop_thread_handles_what_waits_behind_the_first_sample():
    router, ex, estop, _ = _router()
    waiting = [_sample(_cmd(arm_pb2.ARM_COMMAND_ESTOP, i).SerializeToString()) for i in range(2, 6)]
    first = [_sample(_cmd(arm_pb2.ARM_COMMAND_ESTOP, 1).SerializeToString())]
    router.pending_estop = lambda: waiting.pop(0) if waiting else None

    def recv():
        if first:
            return first.pop()
        raise RuntimeError("undeclared")  # the service stops

    t = threading.Thread(target=router.serve_estops, args=(recv,))
    t.start()
    t.join(5)
    try:
        assert not t.is_alive() and estop.active and router.info["estops"] == "5"
        wait_until(lambda: sorted(_acked_ids(ex)) == [1, 2, 3, 4, 5], 5, "every ESTOP acknowledged")
    finally:
        router.close()


def test_estop_on_arm_command_latches_on_arrival_ahead_of_the_queued_commands():
    router, ex, estop, _ = _router()
    try:
        router.on_command(_cmd(arm_pb2.ARM_COMMAND_HOME, 1))
        router.on_command(_cmd(arm_pb2.ARM_COMMAND_ESTOP, 2))
        assert ex.handled == [] and estop.active  # the HOME still waits; the ESTOP did not
        assert router.info["estops"] == "1"
        wait_until(lambda: 2 in _acked_ids(ex), 5, "the ESTOP acknowledged")
        # the HOME arrived before the e-stop: refused when its turn comes, never run after a reset
        assert router.handle_next(0.0) and ex.handled == []
        assert router.commands.drop_reasons == {"estop_discarded": 1}
        assert ex.refused[-1][:2] == (1, arm_pb2.FAILURE_ESTOP)
        assert not router.handle_next(0.0)  # nothing else waits
    finally:
        router.close()


def test_commands_are_handled_in_order_of_arrival():
    router, ex, _, _ = _router()
    try:
        for i in range(1, 4):
            router.on_command(_cmd(arm_pb2.ARM_COMMAND_HOME, i))
        while router.handle_next(0.0):
            pass
        assert [c.command_id for c in ex.handled] == [1, 2, 3] and router.commands.processed == 3
    finally:
        router.close()


def test_a_flood_beyond_the_queue_is_dropped_at_the_cost_of_a_put():
    from harvest_arm.router import COMMAND_QUEUE

    router, ex, _, _ = _router()
    try:
        for i in range(COMMAND_QUEUE + 10):
            router.on_command(_cmd(arm_pb2.ARM_COMMAND_HOME, i))
        assert router.commands.drop_reasons == {"queue_full": 10} and ex.handled == []
    finally:
        router.close()


def test_reset_is_refused_on_arm_command_and_anything_but_reset_on_arm_reset():
    router, ex, estop, _ = _router()
    try:
        router.on_command(_cmd(arm_pb2.ARM_COMMAND_RESET, 3))
        router.on_reset(_cmd(arm_pb2.ARM_COMMAND_HOME, 4))
        assert ex.handled == []
        assert router.commands.drop_reasons == {"reset_not_permitted": 1}
        assert router.resets.drop_reasons == {"not_reset": 1}
        assert [(i, f) for i, f, _ in ex.refused] == [
            (3, arm_pb2.FAILURE_BAD_COMMAND),
            (4, arm_pb2.FAILURE_BAD_COMMAND),
        ]
    finally:
        router.close()


def test_stale_commands_and_resets_are_counted_and_not_handled():
    router, ex, _, _ = _router()
    try:
        ex.stale = "stale_command"
        router.on_command(_cmd(arm_pb2.ARM_COMMAND_HOME, 1))
        router.handle_next(0.0)
        router.on_reset(_cmd(arm_pb2.ARM_COMMAND_RESET, 2))
        assert ex.handled == []
        assert router.commands.drop_reasons == {"stale_command": 1}
        assert router.resets.drop_reasons == {"stale_command": 1}
    finally:
        router.close()


def test_a_command_whose_handler_fails_is_a_handler_error():
    router, ex, _, _ = _router()
    try:
        ex.crash = True
        router.on_command(_cmd(arm_pb2.ARM_COMMAND_HOME, 1))
        router.handle_next(0.0)
        assert router.commands.drop_reasons == {"handler_error": 1}
    finally:
        router.close()


def test_reset_clears_only_the_estops_taken_in_before_its_stamp():
    router, ex, estop, robot = _router()
    try:
        router.on_command(_cmd(arm_pb2.ARM_COMMAND_ESTOP, 1))  # taken in at robot time 5 s
        router.on_reset(_cmd(arm_pb2.ARM_COMMAND_RESET, 2, stamp_ns=4_000_000_000))  # stamped before it
        assert estop.active and router.resets.drop_reasons == {"estop_after_reset": 1}
        assert ex.refused[-1][:2] == (2, arm_pb2.FAILURE_ESTOP) and "send RESET again" in ex.refused[-1][2]
        robot.now_ns = 6_000_000_000
        router.on_reset(_cmd(arm_pb2.ARM_COMMAND_RESET, 3, stamp_ns=6_000_000_000))
        assert not estop.active and router.resets.processed == 1
    finally:
        router.close()


def test_reset_takes_in_what_waits_in_the_estop_channel_first():
    router, ex, estop, robot = _router()
    try:
        waiting = [_sample(_cmd(arm_pb2.ARM_COMMAND_ESTOP, 9).SerializeToString())]
        router.pending_estop = lambda: waiting.pop() if waiting else None
        robot.now_ns = 7_000_000_000  # the ESTOP is taken in now, after the RESET's stamp
        router.on_reset(_cmd(arm_pb2.ARM_COMMAND_RESET, 2, stamp_ns=6_000_000_000))
        assert estop.active and router.resets.drop_reasons == {"estop_after_reset": 1}
        assert ex.handled == []
    finally:
        router.close()


def test_without_a_robot_clock_a_reset_after_an_estop_is_refused():
    router, ex, estop, robot = _router()
    try:
        robot.now_ns = None
        router.on_command(_cmd(arm_pb2.ARM_COMMAND_ESTOP, 1))
        router.on_reset(_cmd(arm_pb2.ARM_COMMAND_RESET, 2, stamp_ns=9_000_000_000))
        assert estop.active and "no robot clock" in ex.refused[-1][2]
    finally:
        router.close()


@pytest.mark.parametrize("robot_ns", [5_000_000_000, None])
def test_estop_taken_records_the_robot_clock_when_there_is_one(robot_ns):
    robot = Robot()
    robot.now_ns = robot_ns
    taken = EStopTaken(robot.read_state)
    assert taken.after(0) is None  # no e-stop yet: nothing to order after
    taken.mark()
    assert taken.robot_ns == robot_ns and taken.monotonic_s is not None
