"""The arm service: Zenoh wiring around :class:`~harvest_arm.executive.ArmExecutive`.

Subscribes ``targets`` (PickingTargets), ``arm_command`` (ArmCommand), ``arm_estop`` (ArmCommand ESTOP, at
real-time priority) and ``arm_reset`` (ArmCommand RESET: its own key, for its own permission). Publishes
``arm_result`` (ArmResult: accepted / queued / refused / step done with timings / succeeded / failed with a
reason), ``arm_state`` (ArmState, every ``state_period_s``) and ``heartbeat`` (for the robot side's watchdog);
answers ``arm/result/final`` (the final result of a command). The ``sim`` backend also publishes
``joint_trajectory`` and ``gripper_command`` and subscribes ``joint_state``; the ``franka`` backend reads the
robot itself and the service publishes its states as ``joint_state`` (200 Hz, :mod:`harvest_arm.joint_relay`).
E-stop sources: any message on ``arm_estop`` (even one that does not decode: fail-safe), ESTOP on
``arm_command``, the terminal key (``estop_key``), the serial gripper's ``ESTOP`` line; each halts the robot at
once and latches until RESET on ``arm_reset`` (one stamped after the newest e-stop). ``arm_estop`` is received,
and its acknowledgements published, on a second Zenoh session of its own; ``arm_command`` on a third, ``arm_reset`` on a
fourth (docs/arm.md, "E-stop"). Commands older than
``command_ttl_s`` or stamped ahead of the robot clock are refused (ESTOP and STOP never are). The health is OK
only while the arm is idle or busy; ``info.mode`` is its mode.
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import sys
import threading
import time

import zenoh

from harvest.v1 import arm_pb2, health_pb2
from harvest_arm.config import ArmConfig
from harvest_arm.errors import ArmError
from harvest_core.channels import FifoChannel
from harvest_core.errors import DecodeError, QueryRefused
from harvest_core.keys import ARM_FINAL_RESULT, queryable_key, stream
from harvest_core.pubsub import PacedSubscriber, RateLimitedLog, TypedPublisher, decode
from harvest_core.robot import BASE_FRAME
from harvest_core.service import ServiceNode, ServiceSpec
from harvest_core.session import open_session

log = logging.getLogger(__name__)
ESTOP_CHANNEL = 512  # e-stop messages held in Zenoh before the link is held back (a backlog a real ESTOP waits behind)
ESTOP_BATCH = 4096  # handled at most under one hold of the safety lock
RESET_INTAKE_HZ = 100.0  # RESETs handled per second at most (an operator sends one)


def make_backend(cfg: ArmConfig, node: ServiceNode):
    if cfg.backend == "sim":
        from harvest_arm.backends.sim import ZenohSimBackend

        return ZenohSimBackend(node)
    from harvest_arm.backends.franka import FrankaBackend
    from harvest_arm.backends.panda import PandaBackend

    return (PandaBackend if cfg.backend == "panda" else FrankaBackend)(
        cfg.franka_ip,
        use_hand=cfg.gripper == "backend",
        realtime=cfg.franka_realtime,
        watchdog_s=cfg.watchdog_s,
        stall_s=cfg.deadman_ms / 1000.0,
        robot_model=cfg.model,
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


def raise_priority(nice: int, rt_priority: int = 0) -> str:
    """Raise every thread of this process (Zenoh's included; later ones inherit it) to SCHED_RR at
    ``rt_priority`` (when > 0), else to ``nice``; what is in effect, in words. Linux only. Without the permission
    (CAP_SYS_NICE) the process keeps its priority and says so once. Nice alone does little where the kernel
    groups processes by session (autogroup): a real-time policy is what puts the e-stop thread ahead of other
    jobs' processes on a loaded machine."""
    tasks = "/proc/self/task"
    if not os.path.isdir(tasks) or (nice == 0 and rt_priority <= 0):
        return "default"
    try:
        for tid in os.listdir(tasks):
            try:
                if rt_priority > 0:
                    os.sched_setscheduler(int(tid), os.SCHED_RR, os.sched_param(rt_priority))
                else:
                    os.setpriority(os.PRIO_PROCESS, int(tid), nice)
            except ProcessLookupError:  # a thread that ended meanwhile
                continue
    except PermissionError:
        log.info("runs at its default priority: SCHED_RR / nice need CAP_SYS_NICE (docs/arm.md, E-stop)")
        return "default (no CAP_SYS_NICE)"
    return f"SCHED_RR {rt_priority}" if rt_priority > 0 else f"nice {nice}"


def health_of(st: arm_pb2.ArmState) -> tuple[health_pb2.HealthState, str]:
    """The service's health for its arm state: OK only while idle or busy; an e-stopped or faulted arm is
    DEGRADED with the reason (``harvest status`` shows it; issue: status said OK for an e-stopped arm)."""
    if st.mode in (arm_pb2.ARM_MODE_IDLE, arm_pb2.ARM_MODE_BUSY):
        return health_pb2.HEALTH_OK, ""
    if st.mode == arm_pb2.ARM_MODE_ESTOPPED:
        return health_pb2.HEALTH_DEGRADED, f"ESTOPPED: e-stop latched ({st.detail}); RESET on arm/reset clears it"
    mode = arm_pb2.ArmMode.Name(st.mode).removeprefix("ARM_MODE_")
    return health_pb2.HEALTH_DEGRADED, f"{mode}: {st.detail or 'no reason given'}"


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
    from harvest_arm.intake import EStopAcks, estop_ack, reset_before_estop, robot_now_ns
    from harvest_arm.primitive import HarvestPrimitive
    from harvest_arm.safety import EStopLatch

    # A flood's callbacks hold the GIL in turns of the switch interval (default 5 ms): the e-stop's threads get
    # it within a millisecond
    sys.setswitchinterval(0.001)
    # a process of its own (`harvest run arm`), not a service run in a thread of another program (tests)
    if threading.current_thread() is threading.main_thread():
        node.info["scheduling"] = raise_priority(cfg.nice, cfg.realtime_priority)
    estop = EStopLatch()

    # when the newest e-stop message (from any source) was taken in: monotonic, and on the robot clock when the
    # backend has a state (a RESET stamped before it clears nothing: reset_before_estop)
    estop_taken: dict = {"monotonic_s": None, "robot_ns": None}

    def taken_in() -> None:
        estop_taken["monotonic_s"] = time.monotonic()
        try:
            estop_taken["robot_ns"] = robot_now_ns(backend.read_state())
        except ArmError:
            estop_taken["robot_ns"] = None

    def trigger(reason: str) -> None:  # the terminal key's and the serial line's e-stop
        taken_in()
        estop.trigger(reason)

    backend = make_backend(cfg, node)
    serial = None
    if cfg.gripper == "serial":
        from harvest_arm.gripper_serial import SerialGripper

        serial = SerialGripper(
            cfg.serial_port, cfg.serial_baud, on_estop=trigger, reply_timeout_s=cfg.gripper_timeout_s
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
    # The e-stop path has a Zenoh session of its own: its link to the router and its receive thread carry only
    # arm/estop (and the acknowledgements), so a flood on any other key, arm/command and arm/reset included,
    # queues on another link and never in front of an ESTOP (docs/arm.md, "E-stop").
    estop_session = open_session(node.config.zenoh, node.stop_event, wait_s=node.config.router_wait_s)
    res = stream("arm_result")
    res_key = res.key(node.robot)
    # acknowledgements (e-stop, reset) at real-time priority, express: never queued behind ordinary results
    urgent_results = TypedPublisher(
        estop_session, res_key, res.message, res.delivery, node.counters_for(res_key), realtime=True, express=True
    )
    executive = ArmExecutive(primitive, results.put, node.robot, publish_urgent=urgent_results.put)
    estop.add_listener(lambda _reason: executive.on_estop_latched())  # from any source: nothing queued runs

    def on_refusals_withheld(n: int) -> None:
        node.info["refusals_withheld"] = str(n)

    executive.on_refusal_withheld = on_refusals_withheld
    target_counters = node.counters_for(stream("targets").key(node.robot))

    def on_targets(item) -> None:
        if executive.on_targets(item.message):
            target_counters.on_processed()

    node.subscriber("targets", on_message=on_targets)
    executive.on_target_rejected = target_counters.on_dropped
    # ESTOP is latched on the e-stop thread as soon as it takes it from its channel, ahead of any command queue;
    # so is any other message on arm/estop, even one that does not decode (fail-safe). Each e-stop message starts a
    # new e-stop epoch: commands still waiting in `pending` from an earlier epoch are refused (FAILURE_ESTOP)
    # when their turn comes, so nothing sent before an e-stop runs after its reset. RESET comes only on its own
    # key (arm/reset: the access-control config grants it apart from ordinary commands), on a link of its own,
    # under the same lock as ESTOP; it clears only the e-stops taken in before its stamp, so a RESET that
    # overtakes an ESTOP sent after it (another link) clears nothing. The rest queue in order.
    pending: FifoChannel = FifoChannel(1024)
    epoch = {"n": 0}
    safety_lock = threading.Lock()
    counters = node.counters_for(stream("arm_command").key(node.robot))
    reset_counters = node.counters_for(stream("arm_reset").key(node.robot))
    estop_key_expr = stream("arm_estop").key(node.robot)
    estop_counters = node.counters_for(estop_key_expr)

    def ack(ids: list[int], _messages: int) -> None:
        try:  # the robot clock now: a RESET stamped at or after it clears this e-stop (reset_before_estop)
            stamp = max(robot_now_ns(backend.read_state()), estop_taken["robot_ns"] or 0)
        except ArmError:
            stamp = 0
        executive.send_urgent(estop_ack(ids, node.robot, stamp))

    acks = EStopAcks(ack, period_s=cfg.estop_ack_period_s).start()

    def latch(command_id: int | None, reason: str) -> None:
        with safety_lock:
            taken_in()
            estop.trigger(reason)  # logged, listeners run (the backend halts, queued commands dropped) if not latched
            epoch["n"] += 1
        acks.add(command_id)
        node.info["estops"] = str(epoch["n"])

    bad_estops = RateLimitedLog(every=10_000)
    # arm/estop is received into a bounded channel in Zenoh itself (no Python, no GIL on the receive thread) and
    # handled in batches on a thread of its own: a flood on arm/estop costs a few microseconds of Python per
    # message and one latch and one acknowledgement per batch, so the thread keeps up and a real ESTOP waits
    # behind a batch, not behind a backlog in the link. A full channel holds the link back (BLOCK).
    estop_sub = estop_session.declare_subscriber(estop_key_expr, zenoh.handlers.FifoChannel(ESTOP_CHANNEL))

    def handle_estops(samples: list) -> None:
        """Every message latches; ESTOPs' command ids are acknowledged, the rest are counted (fail-safe)."""
        ids: list[int] = []
        reason = ""
        for sample in samples:
            estop_counters.on_received()
            payload = sample.payload.to_bytes()
            cmd = None
            if not payload:
                estop_counters.on_malformed("empty")
            else:
                try:
                    cmd = decode(payload, arm_pb2.ArmCommand, str(sample.encoding))
                except DecodeError:
                    estop_counters.on_malformed()
            if cmd is not None and cmd.type == arm_pb2.ARM_COMMAND_ESTOP:
                ids.append(cmd.command_id)
                reason = reason or f"ESTOP command {cmd.command_id}"
            else:
                if cmd is not None:  # latched, but not acknowledged by id: only an ESTOP is
                    estop_counters.on_dropped("not_estop")
                what = "an undecodable message" if cmd is None else f"a command of type {cmd.type}"
                bad_estops("%s on %s latched the e-stop (fail-safe)", what, estop_key_expr)
                reason = reason or f"{what} on arm/estop (fail-safe)"
            estop_counters.on_processed()
        taken_in()
        estop.trigger(reason)  # logged, listeners run (the backend halts, queued commands dropped) if not latched
        epoch["n"] += len(samples)
        acks.add_batch(ids, len(samples))
        node.info["estops"] = str(epoch["n"])

    def drain_estops() -> None:
        """What waits in the e-stop channel, handled now (under safety_lock)."""
        batch: list = []
        while len(batch) < ESTOP_BATCH and (sample := estop_sub.try_recv()) is not None:
            batch.append(sample)
        if batch:
            handle_estops(batch)

    def estop_loop() -> None:
        while True:
            try:
                first = estop_sub.recv()  # blocks in Zenoh, without the GIL
            except Exception:  # the subscriber was undeclared: the service stops
                return
            with safety_lock:
                handle_estops([first])
                drain_estops()

    estop_thread = threading.Thread(target=estop_loop, name="arm-estop", daemon=True)

    def on_command(item) -> None:  # empty payloads never get here (harvest_core.pubsub)
        kind = item.message.type
        if kind == arm_pb2.ARM_COMMAND_ESTOP:
            latch(item.message.command_id, f"ESTOP command {item.message.command_id} on arm/command")
            counters.on_processed()
            return
        if kind == arm_pb2.ARM_COMMAND_RESET:
            counters.on_dropped("reset_not_permitted")
            executive.refuse(
                item.message.command_id,
                arm_pb2.FAILURE_BAD_COMMAND,
                f"RESET is accepted only on {reset_counters.key} (its own permission)",
            )
            return
        if not pending.put((epoch["n"], item)):
            counters.on_dropped("queue_full")

    def on_reset(item) -> None:
        if item.message.type != arm_pb2.ARM_COMMAND_RESET:
            reset_counters.on_dropped("not_reset")
            executive.refuse(item.message.command_id, arm_pb2.FAILURE_BAD_COMMAND, "only RESET on this key")
            return
        if (stale := executive.refuse_if_stale(item.message)) is not None:
            reset_counters.on_dropped(stale)
            return
        with safety_lock:
            drain_estops()  # what waits in the e-stop channel is taken in first
            if (why := _estop_since(item.message)) is not None:
                reset_counters.on_dropped("estop_after_reset")
                executive.refuse(item.message.command_id, arm_pb2.FAILURE_ESTOP, f"refused: {why}")
                return
            executive.on_command(item.message)
        reset_counters.on_processed()

    def _estop_since(reset: arm_pb2.ArmCommand) -> str | None:
        if (taken_s := estop_taken["monotonic_s"]) is None:
            return None
        if (estop_robot_ns := estop_taken["robot_ns"]) is None:  # no robot state then: from the time since
            try:
                now_mono = time.monotonic()
                estop_robot_ns = robot_now_ns(backend.read_state(), now_mono) - int((now_mono - taken_s) * 1e9)
            except ArmError as exc:
                return f"no robot clock to order this RESET after the e-stop: {exc}"
        return reset_before_estop(reset.header.stamp_ns, estop_robot_ns)

    # arm/command on a third session: its intake is paced (command_intake_hz) and a flood beyond it is held back
    # in its own link, slowing the flooder at the router, while joint states and targets flow on the main link
    # and the e-stop on its own
    command_session = open_session(node.config.zenoh, node.stop_event, wait_s=node.config.router_wait_s)
    command_intake = PacedSubscriber(
        command_session, counters.key, arm_pb2.ArmCommand, on_command, counters,
        capacity=1024, max_rate_hz=cfg.command_intake_hz, name="arm-commands",
    )  # fmt: skip
    # RESET on a link of its own, neither the e-stop's (a flood on arm/reset, at the e-stop's priority, must not
    # queue in front of an ESTOP) nor the commands' (a command flood must not hold a RESET back). In a ring (a RESET flood never holds the link back: what it drops leaves the arm latched),
    # paced. The two links do not keep their order: a RESET clears only the e-stops taken in before its stamp.
    reset_session = open_session(node.config.zenoh, node.stop_event, wait_s=node.config.router_wait_s)
    reset_intake = PacedSubscriber(
        reset_session, reset_counters.key, arm_pb2.ArmCommand, on_reset, reset_counters,
        capacity=64, max_rate_hz=RESET_INTAKE_HZ, ring=True, name="arm-resets",
    )  # fmt: skip
    estop_thread.start()
    # The final result of a command stays queryable: a client away when it was published (router outage,
    # restart) asks for it instead of waiting for ever.
    node.queryable(
        queryable_key(node.robot, ARM_FINAL_RESULT), arm_pb2.ArmResultQuery, arm_pb2.ArmResult, _final_of(executive)
    )
    key = EStopKey(cfg.estop_key, trigger, node.stop_event)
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

    def handle_command(arrived_in: int, item) -> None:
        cmd = item.message
        if arrived_in != epoch["n"]:
            counters.on_dropped("estop_discarded")
            executive.refuse(cmd.command_id, arm_pb2.FAILURE_ESTOP, "discarded: arrived before an e-stop")
            return
        if (stale := executive.refuse_if_stale(cmd)) is not None:
            counters.on_dropped(stale)
            return
        try:
            executive.on_command(cmd)
        except Exception:  # one bad command must not end the service
            counters.on_dropped("handler_error")
            log.exception("command %d failed in its handler", cmd.command_id)
        else:
            counters.on_processed()

    next_state_s = 0.0
    withheld = 0
    try:
        while not node.stopping:
            got = pending.get(timeout=tick_s)
            if got is not None:
                handle_command(*got)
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
            node.info["mode"] = arm_pb2.ArmMode.Name(st.mode).removeprefix("ARM_MODE_")
            if hasattr(backend, "health_info"):  # the franka backend's 1 kHz loop timing
                node.info.update(backend.health_info())
            health, reason = health_of(st)  # the reason is never empty for DEGRADED
            node.set_state(health, reason)
    finally:
        executive.close()
        acks.close()
        closers = (
            command_intake.close,
            command_session.close,
            estop_sub.undeclare,
            reset_intake.close,
            reset_session.close,
        )
        for closer in (*closers, urgent_results.close, estop_session.close):
            try:
                closer()
            except Exception:
                log.debug("closing the e-stop session failed", exc_info=True)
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
