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
from harvest_core.errors import QueryRefused
from harvest_core.keys import ARM_FINAL_RESULT, queryable_key, stream
from harvest_core.pubsub import PacedSubscriber, TypedPublisher
from harvest_core.ratelog import log_this_one
from harvest_core.robot import BASE_FRAME
from harvest_core.service import ServiceNode, ServiceSpec
from harvest_core.session import open_session

log = logging.getLogger(__name__)
ESTOP_CHANNEL = 512  # e-stop messages held in Zenoh before the link is held back (a backlog a real ESTOP waits behind)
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


class ArmNode:
    """The Zenoh side of the arm around its pure parts: the backend (chosen in one place, :func:`make_backend`),
    the primitive, the :class:`~harvest_arm.executive.ArmExecutive` and the
    :class:`~harvest_arm.router.CommandRouter`. The main session carries targets, results, states and the
    heartbeat (:meth:`_declare_main`); the e-stop, the commands and the resets each have a session of their own
    (:meth:`_declare_estop`, :meth:`_declare_intakes`; docs/arm.md, "E-stop")."""

    def __init__(self, node: ServiceNode, cfg: ArmConfig) -> None:
        from harvest_arm.executive import ArmExecutive
        from harvest_arm.primitive import HarvestPrimitive
        from harvest_arm.router import CommandRouter, EStopTaken
        from harvest_arm.safety import EStopLatch

        self.node, self.cfg = node, cfg
        self.serial = self.relay = self.key = None
        # A flood's callbacks hold the GIL in turns of the switch interval (default 5 ms): the e-stop's threads get
        # it within a millisecond
        sys.setswitchinterval(0.001)
        # a process of its own (`harvest run arm`), not a service run in a thread of another program (tests)
        if threading.current_thread() is threading.main_thread():
            node.info["scheduling"] = raise_priority(cfg.nice, cfg.realtime_priority)
        self.estop = EStopLatch()
        self.taken = EStopTaken(lambda: self.backend.read_state())
        self.backend = make_backend(cfg, node)
        if cfg.gripper == "serial":
            from harvest_arm.gripper_serial import SerialGripper

            self.serial = SerialGripper(
                cfg.serial_port, cfg.serial_baud, on_estop=self._trigger, reply_timeout_s=cfg.gripper_timeout_s
            )
            self.serial.open()
        self.backend.connect()
        self.estop.add_listener(lambda _reason: self.backend.stop())  # halt at once, not at the next control tick
        if getattr(self.backend, "publishes_joint_state", False):  # a backend that owns the robot (franka)
            from harvest_arm.joint_relay import JointStateRelay

            self.relay = JointStateRelay(
                lambda: self.backend.read_state(max_age_s=cfg.deadman_ms / 1000.0),
                node.publisher("joint_state").put,
                node.robot,
            ).start()
        self.primitive = HarvestPrimitive(cfg, self.backend, estop=self.estop, serial_gripper=self.serial)
        self._declare_main()
        self._declare_estop()
        self.executive = ArmExecutive(
            self.primitive, self.results.put, node.robot, publish_urgent=self.urgent_results.put
        )
        self.estop.add_listener(lambda _reason: self.executive.on_estop_latched())  # any source: nothing queued runs
        self.executive.on_refusal_withheld = self._on_refusals_withheld
        self._subscribe_targets()
        self.router = CommandRouter(
            self.executive,
            self.estop,
            self.taken,
            node.robot,
            commands=node.counters_for(stream("arm_command").key(node.robot)),
            resets=node.counters_for(stream("arm_reset").key(node.robot)),
            estops=node.counters_for(stream("arm_estop").key(node.robot)),
            ack_period_s=cfg.estop_ack_period_s,
            info=node.info,
        ).start()
        self._subscribe_estop()
        self._declare_intakes()
        self.estop_thread.start()
        # The final result of a command stays queryable: a client away when it was published (router outage,
        # restart) asks for it instead of waiting for ever.
        node.queryable(
            queryable_key(node.robot, ARM_FINAL_RESULT),
            arm_pb2.ArmResultQuery,
            arm_pb2.ArmResult,
            _final_of(self.executive),
        )

    def _trigger(self, reason: str) -> None:  # the terminal key's and the serial line's e-stop
        self.taken.mark()
        self.estop.trigger(reason)

    def _on_refusals_withheld(self, n: int) -> None:
        self.node.info["refusals_withheld"] = str(n)

    # ---- declarations -------------------------------------------------------------------------------------------
    def _declare_main(self) -> None:
        self.results = self.node.publisher("arm_result")
        self.states = self.node.publisher("arm_state")

    def _declare_estop(self) -> None:
        """The e-stop path has a Zenoh session of its own: its link to the router and its receive thread carry
        only arm/estop (and the acknowledgements), so a flood on any other key, arm/command and arm/reset
        included, queues on another link and never in front of an ESTOP (docs/arm.md, "E-stop")."""
        node = self.node
        self.estop_session = open_session(node.config.zenoh, node.stop_event, wait_s=node.config.router_wait_s)
        res = stream("arm_result")
        res_key = res.key(node.robot)
        # acknowledgements (e-stop, reset) at real-time priority, express: never queued behind ordinary results
        self.urgent_results = TypedPublisher(
            self.estop_session,
            res_key,
            res.message,
            res.delivery,
            node.counters_for(res_key),
            realtime=True,
            express=True,
        )

    def _subscribe_targets(self) -> None:
        executive = self.executive
        target_counters = self.node.counters_for(stream("targets").key(self.node.robot))

        def on_targets(item) -> None:
            if executive.on_targets(item.message):
                target_counters.on_processed()

        self.node.subscriber("targets", on_message=on_targets)
        executive.on_target_rejected = target_counters.on_dropped

    def _subscribe_estop(self) -> None:
        """arm/estop is received into a bounded channel in Zenoh itself (no Python, no GIL on the receive thread)
        and handled in batches on a thread of its own: a flood on arm/estop costs a few microseconds of Python
        per message and one latch and one acknowledgement per batch, so the thread keeps up and a real ESTOP waits
        behind a batch, not behind a backlog in the link. A full channel holds the link back (BLOCK)."""
        key = stream("arm_estop").key(self.node.robot)
        self.estop_sub = self.estop_session.declare_subscriber(key, zenoh.handlers.FifoChannel(ESTOP_CHANNEL))
        self.router.pending_estop = self.estop_sub.try_recv
        self.estop_thread = threading.Thread(
            target=self.router.serve_estops, args=(self.estop_sub.recv,), name="arm-estop", daemon=True
        )

    def _declare_intakes(self) -> None:
        node, cfg, router = self.node, self.cfg, self.router
        # arm/command on a third session: its intake is paced (command_intake_hz) and a flood beyond it is held
        # back in its own link, slowing the flooder at the router, while joint states and targets flow on the main
        # link and the e-stop on its own
        self.command_session = open_session(node.config.zenoh, node.stop_event, wait_s=node.config.router_wait_s)
        self.command_intake = PacedSubscriber(
            self.command_session, router.commands.key, arm_pb2.ArmCommand, _message(router.on_command),
            router.commands, capacity=1024, max_rate_hz=cfg.command_intake_hz, name="arm-commands",
        )  # fmt: skip
        # RESET on a link of its own, neither the e-stop's (a flood on arm/reset, at the e-stop's priority, must
        # not queue in front of an ESTOP) nor the commands' (a command flood must not hold a RESET back). In a ring
        # (a RESET flood never holds the link back: what it drops leaves the arm latched), paced. The two links do
        # not keep their order: a RESET clears only the e-stops taken in before its stamp.
        self.reset_session = open_session(node.config.zenoh, node.stop_event, wait_s=node.config.router_wait_s)
        self.reset_intake = PacedSubscriber(
            self.reset_session, router.resets.key, arm_pb2.ArmCommand, _message(router.on_reset),
            router.resets, capacity=64, max_rate_hz=RESET_INTAKE_HZ, ring=True, name="arm-resets",
        )  # fmt: skip

    # ---- the loop -----------------------------------------------------------------------------------------------
    def run(self) -> None:
        from harvest_arm.estop_key import EStopKey

        node, cfg = self.node, self.cfg
        self.key = EStopKey(cfg.estop_key, self._trigger, node.stop_event)
        node.info["backend"] = cfg.backend
        node.info["gripper"] = cfg.gripper
        node.info["estop_key"] = cfg.estop_key if self.key.start() else "off (stdin is not a terminal)"
        self.heartbeat = heartbeat = node.heartbeat(cfg.heartbeat_period_s)
        if self.backend.watchdog is not None:  # a backend that runs the robot-side watchdog here (franka)
            heartbeat.add_listener(self.backend.watchdog.beat)
        heartbeat.beat(force=True)  # before any command runs: the robot side accepts the first trajectory
        # ... and before each command: after a freeze (SIGSTOP, a stall) the robot side's watchdog refuses commands
        # until a beat comes, and the loop's next beat could follow the executive's first command
        self.primitive.before_command = lambda: heartbeat.beat(force=True)
        self.executive.start()
        gc.collect()  # the start-up heap out of the collector's reach: no full-GC pauses on the
        gc.freeze()  # thread that timestamps robot states (deadman)
        node.set_state(health_pb2.HEALTH_OK)
        log.info("arm ready: backend %s, home %s", cfg.backend, self.primitive.home_q.round(3).tolist())
        tick_s = min(cfg.state_period_s, cfg.heartbeat_period_s)
        next_state_s = 0.0
        self._withheld = 0
        try:
            while not node.stopping:
                self.router.handle_next(tick_s)  # the next command, or a tick without one
                self._beat()
                now_s = time.monotonic()
                if now_s >= next_state_s:
                    next_state_s = now_s + cfg.state_period_s
                    self._publish_state()
        finally:
            self.close()

    def _beat(self) -> None:
        """Beat only while the motion in progress is monitored: a stuck monitor must let the robot side stop the
        robot, even though this loop (and the liveliness token) still run."""
        stall_s = self.primitive.monitor_stall_s()
        if stall_s <= self.primitive.deadman_s:
            self.heartbeat.beat()
            return
        self._withheld += 1
        self.node.info["heartbeats_withheld"] = str(self._withheld)
        if log_this_one(self._withheld, first=1):
            log.error("motion monitor stalled for %.3f s: heartbeat withheld", stall_s)

    def _publish_state(self) -> None:
        node = self.node
        st = _state_message(node, self.executive, self.primitive, self.backend)
        self.states.put(st)
        node.info["mode"] = arm_pb2.ArmMode.Name(st.mode).removeprefix("ARM_MODE_")
        if hasattr(self.backend, "health_info"):  # the franka backend's 1 kHz loop timing
            node.info.update(self.backend.health_info())
        health, reason = health_of(st)  # the reason is never empty for DEGRADED
        node.set_state(health, reason)

    def close(self) -> None:
        self.executive.close()
        self.router.close()
        closers = (
            self.command_intake.close,
            self.command_session.close,
            self.estop_sub.undeclare,
            self.reset_intake.close,
            self.reset_session.close,
        )
        for closer in (*closers, self.urgent_results.close, self.estop_session.close):
            try:
                closer()
            except Exception:
                log.debug("closing the e-stop session failed", exc_info=True)
        if self.key is not None:
            self.key.close()
        if self.relay is not None:
            self.relay.close()
        self.backend.disconnect()
        if self.serial is not None:
            self.serial.close()


def _message(handle):
    """A PacedSubscriber callback from a handler of the decoded message."""
    return lambda item: handle(item.message)


def run(node: ServiceNode, cfg: ArmConfig) -> None:
    ArmNode(node, cfg).run()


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
