"""The arm service over real Zenoh (router on a free port): starts, reports FAULT while no robot state
arrives, refuses motion for lack of state with a reason, and stops cleanly."""

import threading
import time

from harvest.v1 import arm_pb2
from harvest_arm.config import ArmConfig
from harvest_arm.service import SPEC
from harvest_core.keys import Delivery
from harvest_core.pubsub import TypedPublisher, TypedSubscriber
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
                if r.message.kind == arm_pb2.RESULT_FAILED:
                    final = r.message
                    break
                r = results.recv(timeout=0.5)
            if final is not None:
                break
        assert final is not None and final.failure == arm_pb2.FAILURE_NO_ROBOT_STATE
    finally:
        stop.set()
        t.join(10.0)
        router.close()
    assert not t.is_alive()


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
                if r.message.command_id == estop_id:
                    acked = r.message
            assert acked.kind == arm_pb2.RESULT_ACCEPTED and "e-stop latched" in acked.detail
            deadline = time.monotonic() + 20.0
            st = states.recv(timeout=5.0)
            while st is not None and st.message.mode != arm_pb2.ARM_MODE_ESTOPPED and time.monotonic() < deadline:
                st = states.recv(timeout=5.0)
            assert st is not None and st.message.mode == arm_pb2.ARM_MODE_ESTOPPED
            commands.put(arm_pb2.ArmCommand(command_id=2_000_000 + round_, type=arm_pb2.ARM_COMMAND_RESET))
    finally:
        stop.set()
        t.join(10.0)
        router.close()
    assert not t.is_alive()
