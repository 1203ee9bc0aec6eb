"""The arm service: Zenoh wiring around :class:`~harvest_arm.executive.ArmExecutive`.

Subscribes ``targets`` (PickingTargets) and ``arm_command`` (ArmCommand); publishes ``arm_result``
(ArmResult: accepted / queued / refused / step done with timings / succeeded / failed with a reason) and
``arm_state`` (ArmState, every ``state_period_s``). The ``sim`` backend also publishes ``joint_trajectory``
and ``gripper_command`` and subscribes ``joint_state``; the ``franka`` backend reads the robot itself and the
service publishes its states as ``joint_state`` (200 Hz, :mod:`harvest_arm.joint_relay`). E-stop sources: the ESTOP command, the terminal key
(``estop_key``), the serial gripper's ``ESTOP`` line; each halts the robot at once and latches until RESET.
"""

from __future__ import annotations

import argparse
import gc
import logging

from harvest.v1 import arm_pb2, health_pb2
from harvest_arm.config import ArmConfig
from harvest_arm.errors import ArmError
from harvest_core.channels import FifoChannel
from harvest_core.keys import stream
from harvest_core.robot import BASE_FRAME
from harvest_core.service import ServiceNode, ServiceSpec

log = logging.getLogger(__name__)


def make_backend(cfg: ArmConfig, node: ServiceNode):
    if cfg.backend == "sim":
        from harvest_arm.backends.sim import ZenohSimBackend

        return ZenohSimBackend(node)
    from harvest_arm.backends.franka import FrankaBackend

    return FrankaBackend(cfg.franka_ip, use_hand=cfg.gripper == "backend")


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
    states = node.publisher("arm_state")
    executive = ArmExecutive(primitive, results.put, node.robot)
    targets = node.subscriber("targets", on_message=lambda r: executive.on_targets(r.message))
    executive.on_target_rejected = node.counters_for(targets.key).on_dropped
    # ESTOP is handled on Zenoh's callback thread the moment it arrives: latched, acknowledged and counted
    # ahead of any queue, so a flood of other commands can never delay or drop it. Commands that arrived before
    # it and still wait are discarded (refused with FAILURE_ESTOP), so nothing sent before an e-stop runs after
    # its reset; RESET is handled there too, so ESTOP and RESET always apply in their arrival order. The rest
    # queue in order.
    pending: FifoChannel = FifoChannel(1024)
    estops = {"n": 0}
    counters = node.counters_for(stream("arm_command").key(node.robot))

    def on_command(item) -> None:
        if item.size_bytes == 0:  # an empty payload decodes as a default message: it is not a command
            counters.on_malformed("empty")
            return
        kind = item.message.type
        if kind == arm_pb2.ARM_COMMAND_ESTOP:
            executive.on_command(item.message)
            estops["n"] += 1
            node.info["estops"] = str(estops["n"])
            counters.on_processed()
            while (old := pending.get(timeout=0)) is not None:
                executive.refuse(old.message.command_id, arm_pb2.FAILURE_ESTOP, "discarded: arrived before an e-stop")
                counters.on_dropped("estop_discarded")
            return
        if kind == arm_pb2.ARM_COMMAND_RESET:
            executive.on_command(item.message)
            counters.on_processed()
            return
        if not pending.put(item):
            counters.on_dropped("queue_full")

    node.subscriber("arm_command", on_message=on_command)
    key = EStopKey(cfg.estop_key, estop.trigger, node.stop_event)
    node.info["backend"] = cfg.backend
    node.info["gripper"] = cfg.gripper
    node.info["estop_key"] = cfg.estop_key if key.start() else "off (stdin is not a terminal)"
    executive.start()
    gc.collect()  # the start-up heap out of the collector's reach: no full-GC pauses on the
    gc.freeze()  # thread that timestamps robot states (deadman)
    node.set_state(health_pb2.HEALTH_OK)
    log.info("arm ready: backend %s, home %s", cfg.backend, primitive.home_q.round(3).tolist())
    try:
        while not node.stopping:
            item = pending.get(timeout=cfg.state_period_s)
            if item is not None:
                try:
                    executive.on_command(item.message)
                except Exception:  # one bad command must not end the service
                    counters.on_dropped("handler_error")
                    log.exception("command %d failed in its handler", item.message.command_id)
                else:
                    counters.on_processed()
            st = _state_message(node, executive, primitive, backend)
            states.put(st)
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
