"""The arm service over real Zenoh (router on a free port): starts, reports FAULT while no robot state
arrives, refuses motion for lack of state with a reason, and stops cleanly."""

import threading
import time

import pytest

from harvest.v1 import arm_pb2, joint_pb2
from harvest_arm.config import ArmConfig
from harvest_arm.intake import acknowledges
from harvest_arm.service import SPEC
from harvest_core.keys import Delivery
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
from harvest_core.robot_clock import RobotClock
from harvest_core.service import run_service
from harvest_core.session import ZenohSettings, open_session
from tests.helpers import free_port


def test_service_without_robot_state_reports_fault_and_fails_commands_with_the_reason():
    port = free_port()
    router = open_session(ZenohSettings(mode="router", connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    stop = threading.Event()
    cfg = ArmConfig(zenoh=ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"]), deadman_ms=100)
    t = threading.Thread(target=run_service, args=(SPEC, cfg, stop))
    try:
        states = TypedSubscriber(router, "harvest/panda0/arm/state", arm_pb2.ArmState, Delivery.LATEST)
        results = TypedSubscriber(router, "harvest/panda0/arm/result", arm_pb2.ArmResult, Delivery.RELIABLE)
        commands = TypedPublisher(router, "harvest/panda0/arm/command", arm_pb2.ArmCommand, Delivery.RELIABLE)
        t.start()
        st = states.recv(timeout=20.0)
        assert st is not None and st.message.mode == arm_pb2.ARM_MODE_FAULT
        assert "no joint state" in st.message.detail
        final = None
        for _ in range(100):
            commands.put(arm_pb2.ArmCommand(command_id=7, type=arm_pb2.ARM_COMMAND_HOME))
            r = results.recv(timeout=0.5)
            while r is not None:
                if r.message.kind in (arm_pb2.RESULT_FAILED, arm_pb2.RESULT_REFUSED):
                    final = r.message
                    break
                r = results.recv(timeout=0.5)
            if final is not None:
                break
        # refused at once: without a robot clock the command's stamp cannot be checked, nor anything planned
        assert final is not None and final.failure == arm_pb2.FAILURE_NO_ROBOT_STATE, final
        assert "no robot clock" in final.detail
    finally:
        stop.set()
        t.join(10.0)
        router.close()
    assert not t.is_alive()


@pytest.mark.slow  # a command flood for seconds (about 14 s)
def test_estop_is_never_lost_behind_a_command_flood():
    """The attack: an ESTOP sent during a burst of junk on arm/command was dropped as queue_full 5 times of 5."""
    port = free_port()
    router = open_session(ZenohSettings(mode="router", connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
    stop = threading.Event()
    cfg = ArmConfig(zenoh=ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"]), deadman_ms=100, state_period_s=0.5)
    t = threading.Thread(target=run_service, args=(SPEC, cfg, stop))
    try:
        states = TypedSubscriber(router, "harvest/panda0/arm/state", arm_pb2.ArmState, Delivery.LATEST)
        results = TypedSubscriber(
            router, "harvest/panda0/arm/result", arm_pb2.ArmResult, Delivery.RELIABLE, capacity=100_000
        )
        commands = TypedPublisher(router, "harvest/panda0/arm/command", arm_pb2.ArmCommand, Delivery.RELIABLE)
        resets = TypedPublisher(router, "harvest/panda0/arm/reset", arm_pb2.ArmCommand, Delivery.RELIABLE)
        robot, clock = FakeJointStates(router), RobotClock(router, "panda0")  # RESET is stamped on its clock
        t.start()
        assert states.recv(timeout=20.0) is not None
        for round_ in range(5):
            estop_id = 1_000_000 + round_
            for i in range(3000):
                if i == 1500:
                    commands.put(arm_pb2.ArmCommand(command_id=estop_id, type=arm_pb2.ARM_COMMAND_ESTOP))
                commands.put(arm_pb2.ArmCommand(command_id=i, type=arm_pb2.ARM_COMMAND_HOME))
            acked = None
            while acked is None:
                r = results.recv(timeout=10.0)
                assert r is not None, f"round {round_}: no acknowledgement of the ESTOP"
                if acknowledges(r.message, estop_id):  # by itself or within a coalesced burst
                    acked = r.message
            assert acked.kind == arm_pb2.RESULT_ACCEPTED and "e-stop latched" in acked.detail
            deadline = time.monotonic() + 20.0
            st = states.recv(timeout=5.0)
            while st is not None and st.message.mode != arm_pb2.ARM_MODE_ESTOPPED and time.monotonic() < deadline:
                st = states.recv(timeout=5.0)
            assert st is not None and st.message.mode == arm_pb2.ARM_MODE_ESTOPPED
            resets.put(clock.stamp(arm_pb2.ArmCommand(command_id=2_000_000 + round_, type=arm_pb2.ARM_COMMAND_RESET)))
    finally:
        stop.set()
        t.join(10.0)
        robot.close()
        router.close()
    assert not t.is_alive()


class FakeJointStates:
    """Joint states at 100 Hz (the home pose, stamped with this process's monotonic clock): a robot clock for
    the arm to check command stamps against. Nothing executes the arm's trajectories."""

    def __init__(self, session, robot: str = "panda0") -> None:
        from harvest_core.joints import joint_state_msg
        from harvest_core.robot import HOME_SEED_RAD

        pub = TypedPublisher(session, f"harvest/{robot}/arm/joint_state", joint_pb2.JointState, Delivery.LATEST)
        self._stop = threading.Event()

        def run() -> None:
            seq = 0
            while not self._stop.wait(0.01):
                pub.put(joint_state_msg(HOME_SEED_RAD, [0.0] * 7, time.monotonic_ns(), seq, robot))
                seq += 1
            pub.close()

        self._thread = threading.Thread(target=run, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)


class ArmOverZenoh:
    """The arm service in a thread against a router in this process (no robot: motion fails for lack of state)."""

    def __init__(self, **cfg) -> None:
        port = free_port()
        self.router = open_session(ZenohSettings(mode="router", connect=[], listen=[f"tcp/127.0.0.1:{port}"]))
        self.stop = threading.Event()
        config = ArmConfig(zenoh=ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"]), deadman_ms=100, **cfg)
        self.thread = threading.Thread(target=run_service, args=(SPEC, config, self.stop))
        r = self.router
        self.states = TypedSubscriber(r, "harvest/panda0/arm/state", arm_pb2.ArmState, Delivery.LATEST)
        self.results = TypedSubscriber(r, "harvest/panda0/arm/result", arm_pb2.ArmResult, Delivery.RELIABLE)
        self.commands = TypedPublisher(r, "harvest/panda0/arm/command", arm_pb2.ArmCommand, Delivery.RELIABLE)
        self.resets = TypedPublisher(r, "harvest/panda0/arm/reset", arm_pb2.ArmCommand, Delivery.RELIABLE)
        self.thread.start()
        assert self.states.recv(timeout=20.0) is not None

    def result_of(self, command_id: int, timeout_s: float = 10.0) -> arm_pb2.ArmResult:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            r = self.results.recv(timeout=0.5)
            if r is not None and r.message.command_id == command_id:
                return r.message
        raise AssertionError(f"no result of command {command_id}")

    def mode(self, wanted: int, timeout_s: float = 10.0) -> int:
        deadline = time.monotonic() + timeout_s
        mode = None
        while time.monotonic() < deadline and mode != wanted:
            st = self.states.recv(timeout=1.0)
            mode = st.message.mode if st is not None else mode
        return mode

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10.0)
        self.router.close()
        assert not self.thread.is_alive()


def test_reset_needs_its_own_key_so_command_permission_cannot_clear_an_estop():
    """RESET on arm/command (what every commander may write) is refused; only arm/reset (its own ACL
    permission, deploy/zenoh/router-tls-acl.json5) clears the latch."""
    arm = ArmOverZenoh()
    clock, robot = RobotClock(arm.router, "panda0"), None
    try:
        from tests.helpers import wait_matching

        wait_matching(arm.router, "harvest/panda0/arm/reset")
        arm.commands.put(arm_pb2.ArmCommand(command_id=1, type=arm_pb2.ARM_COMMAND_ESTOP))
        assert arm.result_of(1).detail == "e-stop latched"
        assert arm.mode(arm_pb2.ARM_MODE_ESTOPPED) == arm_pb2.ARM_MODE_ESTOPPED
        arm.commands.put(arm_pb2.ArmCommand(command_id=2, type=arm_pb2.ARM_COMMAND_RESET))
        refused = arm.result_of(2)
        assert refused.kind == arm_pb2.RESULT_REFUSED and refused.failure == arm_pb2.FAILURE_BAD_COMMAND
        assert "harvest/panda0/arm/reset" in refused.detail
        assert arm.mode(arm_pb2.ARM_MODE_ESTOPPED) == arm_pb2.ARM_MODE_ESTOPPED  # still latched
        arm.resets.put(arm_pb2.ArmCommand(command_id=3, type=arm_pb2.ARM_COMMAND_HOME))  # only RESET there
        assert arm.result_of(3).kind == arm_pb2.RESULT_REFUSED
        # no robot yet: no clock to check a RESET's stamp against, so it is refused (the e-stop stays latched)
        arm.resets.put(clock.stamp(arm_pb2.ArmCommand(command_id=4, type=arm_pb2.ARM_COMMAND_RESET), wait_s=0))
        refused = arm.result_of(4)
        assert refused.kind == arm_pb2.RESULT_REFUSED and refused.failure == arm_pb2.FAILURE_NO_ROBOT_STATE, refused
        robot = FakeJointStates(arm.router)
        assert arm.mode(arm_pb2.ARM_MODE_ESTOPPED) == arm_pb2.ARM_MODE_ESTOPPED
        arm.resets.put(arm_pb2.ArmCommand(command_id=5, type=arm_pb2.ARM_COMMAND_RESET))  # unstamped
        refused = arm.result_of(5)
        assert refused.kind == arm_pb2.RESULT_REFUSED and "no header.stamp_ns" in refused.detail, refused
        stale = clock.stamp(arm_pb2.ArmCommand(command_id=6, type=arm_pb2.ARM_COMMAND_RESET))
        stale.header.stamp_ns -= 5_000_000_000
        arm.resets.put(stale)
        refused = arm.result_of(6)
        assert refused.kind == arm_pb2.RESULT_REFUSED and "s old on the robot clock (TTL 1 s)" in refused.detail
        assert arm.mode(arm_pb2.ARM_MODE_ESTOPPED) == arm_pb2.ARM_MODE_ESTOPPED  # still latched
        arm.resets.put(clock.stamp(arm_pb2.ArmCommand(command_id=7, type=arm_pb2.ARM_COMMAND_RESET)))
        done = arm.result_of(7)
        assert done.kind == arm_pb2.RESULT_ACCEPTED and done.detail == "e-stop reset"
        assert arm.mode(arm_pb2.ARM_MODE_IDLE) == arm_pb2.ARM_MODE_IDLE  # unlatched
    finally:
        if robot is not None:
            robot.close()
        clock.close()
        arm.close()


def test_a_final_result_published_while_the_client_was_away_can_be_queried():
    """The arm's final result published during a router outage was lost for good; now it stays queryable on
    harvest/<robot>/arm/result/final (by command id, 0 = the newest)."""
    from harvest_core.pubsub import decode, encoding_for

    arm = ArmOverZenoh()
    try:
        arm.results.close()  # the client goes away: nobody receives what the arm publishes now
        key = "harvest/panda0/arm/result/final"

        def query(command_id: int):
            req = arm_pb2.ArmResultQuery(command_id=command_id)
            for reply in arm.router.get(
                key, payload=req.SerializeToString(), encoding=encoding_for(arm_pb2.ArmResultQuery), timeout=5.0
            ):
                if reply.ok is not None:
                    return decode(reply.ok.payload.to_bytes(), arm_pb2.ArmResult)
                return reply.err.payload.to_string()
            return None

        assert "no final result of any command" in query(0)
        for command_id in (11, 12):
            arm.commands.put(arm_pb2.ArmCommand(command_id=command_id, type=arm_pb2.ARM_COMMAND_HOME))
        from tests.helpers import wait_until

        final = wait_until(lambda: (r := query(12)) is not None and not isinstance(r, str) and r, 20.0, "result 12")
        assert final.kind == arm_pb2.RESULT_REFUSED and final.failure == arm_pb2.FAILURE_NO_ROBOT_STATE
        first = query(11)
        assert not isinstance(first, str) and first.command_id == 11 and first.kind == arm_pb2.RESULT_REFUSED
        assert query(0).command_id == 12  # the newest
        assert "no final result of command 99" in query(99)
    finally:
        arm.close()


def test_a_reset_stamped_before_an_estop_does_not_clear_it():
    """RESET and ESTOP come over different links (a flood on arm/reset must not queue in front of an ESTOP), so a
    RESET can arrive after an ESTOP sent after it. Before, a RESET cleared whatever e-stop was latched when it was
    handled; now only the e-stops taken in before its stamp."""
    arm = ArmOverZenoh()
    robot = FakeJointStates(arm.router)
    clock = RobotClock(arm.router, "panda0")
    try:
        from tests.helpers import wait_matching

        wait_matching(arm.router, "harvest/panda0/arm/reset")
        sent_before = clock.stamp(arm_pb2.ArmCommand(command_id=21, type=arm_pb2.ARM_COMMAND_RESET))
        time.sleep(0.05)  # the ESTOP is sent after that RESET was stamped, and arrives first
        arm.commands.put(arm_pb2.ArmCommand(command_id=20, type=arm_pb2.ARM_COMMAND_ESTOP))
        ack = arm.result_of(20)
        assert ack.detail == "e-stop latched" and ack.header.stamp_ns > sent_before.header.stamp_ns
        arm.resets.put(sent_before)
        refused = arm.result_of(21)
        assert refused.kind == arm_pb2.RESULT_REFUSED and refused.failure == arm_pb2.FAILURE_ESTOP, refused
        assert "after this RESET was stamped" in refused.detail
        assert arm.mode(arm_pb2.ARM_MODE_ESTOPPED) == arm_pb2.ARM_MODE_ESTOPPED  # still latched
        fresh = clock.stamp(arm_pb2.ArmCommand(command_id=22, type=arm_pb2.ARM_COMMAND_RESET))
        fresh.header.stamp_ns = max(fresh.header.stamp_ns, ack.header.stamp_ns)  # answers the acknowledgement
        arm.resets.put(fresh)
        assert arm.result_of(22).detail == "e-stop reset"
        assert arm.mode(arm_pb2.ARM_MODE_IDLE) == arm_pb2.ARM_MODE_IDLE
    finally:
        robot.close()
        clock.close()
        arm.close()
