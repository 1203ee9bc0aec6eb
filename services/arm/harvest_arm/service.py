"""The arm service: Zenoh wiring around :class:`~harvest_arm.executive.ArmExecutive`.

Subscribes ``targets`` (PickingTargets), ``arm_command`` (ArmCommand), ``arm_estop`` (ArmCommand ESTOP, at
real-time priority) and ``arm_reset`` (ArmCommand RESET: its own key, for its own permission). Publishes
``arm_result`` (ArmResult: accepted / queued / refused / step done with timings / succeeded / failed with a
reason), ``arm_state`` (ArmState, every ``state_period_s``) and ``heartbeat`` (for the robot side's watchdog);
answers ``arm/result/final`` (the final result of a command). The ``sim`` backend also publishes
``joint_trajectory`` and ``gripper_command`` and subscribes ``joint_state``; the ``franka`` backend reads the
robot itself and the service publishes its states as ``joint_state`` (200 Hz, :mod:`harvest_arm.joint_relay`).
E-stop sources: ESTOP on ``arm_command`` or ``arm_estop``, the terminal key (``estop_key``), the serial
gripper's ``ESTOP`` line; each halts the robot at once and latches until RESET on ``arm_reset``.
"""

from __future__ import annotations

import argparse
import gc
import logging
import threading
import time

from harvest.v1 import arm_pb2, health_pb2
from harvest_arm.config import ArmConfig
from harvest_arm.errors import ArmError
from harvest_core.channels import FifoChannel
from harvest_core.errors import QueryRefused
from harvest_core.keys import ARM_FINAL_RESULT, queryable_key, stream
from harvest_core.robot import BASE_FRAME
from harvest_core.service import ServiceNode, ServiceSpec
from harvest_core.stats import StreamCounters

log = logging.getLogger(__name__)


def make_backend(cfg: ArmConfig, node: ServiceNode):
    if cfg.backend == "sim":
        from harvest_arm.backends.sim import ZenohSimBackend

        return ZenohSimBackend(node)
    from harvest_arm.backends.franka import FrankaBackend

    return FrankaBackend(
        cfg.franka_ip,
        use_hand=cfg.gripper == "backend",
        realtime=cfg.franka_realtime,
        watchdog_s=cfg.watchdog_s,
        stall_s=cfg.deadman_ms / 1000.0,
        robot_model=cfg.robot_model,
    )


def _state_message(node: ServiceNode, executive, primitive, backend) -> arm_pb2.ArmState:
    msg = arm_pb2.ArmState(step=primitive.step, command_id=executive.current_command_id, queued=executive.queued)
    msg.header.robot_id, msg.header.frame_id = node.robot, BASE_FRAME
    try:
        st = backend.read_state(max_age_s=primitive.deadman_s)
        msg.header.stamp_ns = st.stamp_ns
        p = primitive.kin.tcp_position(st.q)
        msg.tcp_base_m.x, msg.tcp_base_m.y, msg.tcp_base_m.z = map(float, p)
        fresh = True
    except ArmError as exc:
        fresh = False
        msg.detail = str(exc)
    if primitive.estop.active:
        msg.mode, msg.detail = arm_pb2.ARM_MODE_ESTOPPED, primitive.estop.reason
    elif not fresh:
        msg.mode = arm_pb2.ARM_MODE_FAULT
    elif executive.busy:
        msg.mode = arm_pb2.ARM_MODE_BUSY
    else:
        msg.mode = arm_pb2.ARM_MODE_IDLE
        msg.detail = msg.detail or executive.last_failure
    return msg


def _final_of(executive):
    def answer(query: arm_pb2.ArmResultQuery) -> arm_pb2.ArmResult:
        r = executive.final_result(query.command_id)
        if r is None:
            which = f"command {query.command_id}" if query.command_id else "any command"
            raise QueryRefused(f"no final result of {which} (not finished, unknown, or forgotten)")
        return r

    return answer


def run(node: ServiceNode, cfg: ArmConfig) -> None:
    from harvest_arm.estop_key import EStopKey
    from harvest_arm.executive import ArmExecutive
    from harvest_arm.primitive import HarvestPrimitive
    from harvest_arm.safety import EStopLatch

    estop = EStopLatch()
    backend = make_backend(cfg, node)
    serial = None
    if cfg.gripper == "serial":
        from harvest_arm.gripper_serial import SerialGripper

        serial = SerialGripper(
            cfg.serial_port, cfg.serial_baud, on_estop=estop.trigger, reply_timeout_s=cfg.gripper_timeout_s
        )
        serial.open()
    backend.connect()
    estop.add_listener(lambda _reason: backend.stop())  # halt at once, not at the next control tick
    relay = None
    if getattr(backend, "publishes_joint_state", False):  # a backend that owns the robot (franka)
        from harvest_arm.joint_relay import JointStateRelay

        relay = JointStateRelay(
            lambda: backend.read_state(max_age_s=cfg.deadman_ms / 1000.0), node.publisher("joint_state").put, node.robot
        ).start()
    primitive = HarvestPrimitive(cfg, backend, estop=estop, serial_gripper=serial)
    results = node.publisher("arm_result")
    # e-stop and reset acknowledgements at real-time priority: never queued behind a flood of ordinary results
    urgent_results = node.publisher("arm_result", realtime=True)
    states = node.publisher("arm_state")
    executive = ArmExecutive(primitive, results.put, node.robot, publish_urgent=urgent_results.put)
    target_counters = node.counters_for(stream("targets").key(node.robot))

    def on_targets(item) -> None:
        if executive.on_targets(item.message):
            target_counters.on_processed()

    node.subscriber("targets", on_message=on_targets)
    executive.on_target_rejected = target_counters.on_dropped
    # ESTOP is handled on Zenoh's callback thread the moment it arrives: latched, acknowledged and counted
    # ahead of any queue, so a flood of other commands can never delay or drop it. Commands that arrived before
    # it and still wait are discarded (refused with FAILURE_ESTOP), so nothing sent before an e-stop runs after
    # its reset. RESET comes only on its own key (arm/reset: the access-control config grants it apart from
    # ordinary commands) and is handled on its callback thread too, under the same lock as ESTOP, so the two
    # always apply whole and in their arrival order. The rest queue in order.
    pending: FifoChannel = FifoChannel(1024)
    estops = {"n": 0}
    safety_lock = threading.Lock()
    counters = node.counters_for(stream("arm_command").key(node.robot))
    reset_counters = node.counters_for(stream("arm_reset").key(node.robot))
    estop_counters = node.counters_for(stream("arm_estop").key(node.robot))

    def latch(item, on: StreamCounters) -> None:
        with safety_lock:
            executive.on_command(item.message)
            estops["n"] += 1
            node.info["estops"] = str(estops["n"])
            on.on_processed()
            while (old := pending.get(timeout=0)) is not None:
                executive.refuse(old.message.command_id, arm_pb2.FAILURE_ESTOP, "discarded: arrived before an e-stop")
                counters.on_dropped("estop_discarded")

    def on_command(item) -> None:  # empty payloads never get here (harvest_core.pubsub)
        kind = item.message.type
        if kind == arm_pb2.ARM_COMMAND_ESTOP:
            latch(item, counters)
            return
        if kind == arm_pb2.ARM_COMMAND_RESET:
            counters.on_dropped("reset_not_permitted")
            executive.refuse(
                item.message.command_id,
                arm_pb2.FAILURE_BAD_COMMAND,
                f"RESET is accepted only on {reset_counters.key} (its own permission)",
            )
            return
        if not pending.put(item):
            counters.on_dropped("queue_full")

    def on_estop(item) -> None:
        if item.message.type != arm_pb2.ARM_COMMAND_ESTOP:
            estop_counters.on_dropped("not_estop")
            executive.refuse(item.message.command_id, arm_pb2.FAILURE_BAD_COMMAND, "only ESTOP on this key")
            return
        latch(item, estop_counters)

    def on_reset(item) -> None:
        if item.message.type != arm_pb2.ARM_COMMAND_RESET:
            reset_counters.on_dropped("not_reset")
            executive.refuse(item.message.command_id, arm_pb2.FAILURE_BAD_COMMAND, "only RESET on this key")
            return
        with safety_lock:
            executive.on_command(item.message)
        reset_counters.on_processed()

    node.subscriber("arm_command", on_message=on_command)
    node.subscriber("arm_reset", on_message=on_reset)
    node.subscriber("arm_estop", on_message=on_estop)
    # The final result of a command stays queryable: a client away when it was published (router outage,
    # restart) asks for it instead of waiting for ever.
    node.queryable(
        queryable_key(node.robot, ARM_FINAL_RESULT), arm_pb2.ArmResultQuery, arm_pb2.ArmResult, _final_of(executive)
    )
    key = EStopKey(cfg.estop_key, estop.trigger, node.stop_event)
    node.info["backend"] = cfg.backend
    node.info["gripper"] = cfg.gripper
    node.info["estop_key"] = cfg.estop_key if key.start() else "off (stdin is not a terminal)"
    heartbeat = node.heartbeat(cfg.heartbeat_period_s)
    if backend.watchdog is not None:  # a backend that runs the robot-side watchdog in this process (franka)
        heartbeat.add_listener(backend.watchdog.beat)
    heartbeat.beat(force=True)  # before any command runs: the robot side accepts the first trajectory
    # ... and before each command: after a freeze (SIGSTOP, a stall) the robot side's watchdog refuses commands
    # until a beat comes, and the loop's next beat could follow the executive's first command
    primitive.before_command = lambda: heartbeat.beat(force=True)
    executive.start()
    gc.collect()  # the start-up heap out of the collector's reach: no full-GC pauses on the
    gc.freeze()  # thread that timestamps robot states (deadman)
    node.set_state(health_pb2.HEALTH_OK)
    log.info("arm ready: backend %s, home %s", cfg.backend, primitive.home_q.round(3).tolist())
    tick_s = min(cfg.state_period_s, cfg.heartbeat_period_s)
    next_state_s = 0.0
    withheld = 0
    try:
        while not node.stopping:
            item = pending.get(timeout=tick_s)
            if item is not None:
                try:
                    executive.on_command(item.message)
                except Exception:  # one bad command must not end the service
                    counters.on_dropped("handler_error")
                    log.exception("command %d failed in its handler", item.message.command_id)
                else:
                    counters.on_processed()
            # Beat only while the motion in progress is monitored: a stuck monitor must let the robot side stop
            # the robot, even though this loop (and the liveliness token) still run.
            stall_s = primitive.monitor_stall_s()
            if stall_s <= primitive.deadman_s:
                heartbeat.beat()
            else:
                withheld += 1
                node.info["heartbeats_withheld"] = str(withheld)
                if withheld == 1 or withheld % 100 == 0:
                    log.error("motion monitor stalled for %.3f s: heartbeat withheld", stall_s)
            now_s = time.monotonic()
            if now_s < next_state_s:
                continue
            next_state_s = now_s + cfg.state_period_s
            st = _state_message(node, executive, primitive, backend)
            states.put(st)
            if hasattr(backend, "health_info"):  # the franka backend's 1 kHz loop timing
                node.info.update(backend.health_info())
            if st.mode == arm_pb2.ARM_MODE_FAULT:
                node.set_state(health_pb2.HEALTH_DEGRADED, st.detail)
            else:
                node.set_state(health_pb2.HEALTH_OK)
    finally:
        executive.close()
        key.close()
        if relay is not None:
            relay.close()
        backend.disconnect()
        if serial is not None:
            serial.close()


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--serial-port", help="serial gripper port; implies gripper=serial")


def _overrides(args: argparse.Namespace) -> list[str]:
    out = []
    if getattr(args, "serial_port", None):
        out += [f"serial_port={args.serial_port}", "gripper=serial"]
    return out


SPEC = ServiceSpec(
    "arm",
    "Panda harvest primitive (pinocchio IK, ruckig), sim/franka backends, safety",
    ArmConfig,
    run,
    add_arguments=_add_arguments,
    overrides_from_args=_overrides,
)
